method: ls           # ls | tls | l1 | dmdc (experiment=paper uses tls, as the paper does)
rtol: 1.0e-10        # relative singular-value cut-off for rank decisions
rank: null           # fixed truncation rank of the regressor (null = by rtol)
accumulate: qr       # qr (streaming R factor, accurate) | gram (normal equations, faster)
chunk_size: 100000   # snapshots per streamed chunk
device: cpu          # cpu | cuda
l1:
  alpha: 1.0e-3        # on unit-norm columns; at 1e-4 FISTA needs far more than max_iter
  max_iter: 5000
  tol: 1.0e-10

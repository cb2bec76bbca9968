# Settings every identification method shares; each conf/identify/<method>.yaml includes them.
rtol: 1.0e-10        # relative singular-value cut-off (of the column-scaled Omega) for rank decisions
rank: null           # fixed truncation rank of the regressor (null = by rtol)
accumulate: refined  # refined (Gram + refinement pass, QR accuracy) | qr (streaming Householder R) | gram (fastest, squares the condition number)
chunk_size: 100000   # snapshots per streamed chunk
device: cpu          # cpu | cuda (needs a CUDA build of torch; the pinned one is CPU-only)

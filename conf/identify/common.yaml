# Settings every identification method shares; each conf/identify/<method>.yaml includes them.
rtol: 1.0e-10        # relative singular-value cut-off (of the column-scaled Omega) for rank decisions
rank: null           # fixed truncation rank of the regressor (null = by rtol)
accumulate: refined  # refined (Gram + refinement pass, QR accuracy) | qr (streaming Householder R) | gram (fastest, squares the condition number)
chunk_size: 100000   # snapshots per streamed chunk
device: cpu          # cpu | cuda (needs a CUDA build of torch; the pinned one is CPU-only)
input_quadratic: false  # true: the products (u_i - u*_i)(u_j - u*_j), i <= j, of the motor thrusts about hover enter the prediction model as 10 more input columns (pipeline/bilinear.py; docs/stages/evaluate.md#leave-one-family-out); false = none, as the paper
bilinear: []        # names of lifted coordinates whose products with the inputs (about hover) enter the model as extra input columns (pipeline/bilinear.py; docs/stages/identify.md); [] = the paper's linear z+ = A z + B u
control_observables: null  # observable entries (as in lift.observables, a subset of its coordinates) of a separate linear model for design and the controllers; null = one model for both, as the paper
relift_steps: null   # steps between re-liftings of the predicted state in open-loop prediction, stored with the model (null = lift once, as the paper)
predictor_observables: null  # observable entries (a subset of lift.observables' coordinates) of the open-loop prediction model; null = every lifted coordinate

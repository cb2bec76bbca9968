# The ladder from experiment=paper as published to experiment=paper_flying (docs/paper.md, "The
# ladder"). `python -m stages.ladder` (`make ladder`) runs each rung's overrides on `experiment`
# with `common` into artifacts/ladder/<rung>/ and writes artifacts/ladder/ladder.{csv,md}. Each
# rung lists all of its overrides, so any one reruns alone:
#   python -m stages.reproduce experiment=paper artifacts_dir=artifacts/ladder/<rung> <common> <overrides>
experiment: paper
common:
  - simulate.test.n_per_case=20   # 20 held-out helices
  - controller=[koopman_lqr]      # the paper's controller only (PID and local LQR: experiment=paper_flying)
  - evaluate.figures=false
  - evaluate.mcap=false
  - simulate.mcap=false
  - progress=false
rungs:
  - name: as_published
    says: "the paper's protocol: TLS, no input excitation, design on the stabilisable part"
    overrides: []
  - name: ls
    says: "least squares keeps the full rank: Table II beaten, but marginal modes no input reaches"
    overrides: [identify=ls]
  - name: tls_excited
    says: "TLS on dithered data"
    overrides: [simulate.excitation.amplitude=0.005]
  - name: ls_excited
    says: "least squares on dithered data (1 % of hover thrust): every helix flown"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005]
  - name: ls_excited_dedup
    says: "repeated observables (p, pdot twice) removed: least squares is unchanged (minimum norm)"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, lift=dedup]
  - name: tls_excited_dedup
    says: "repeated observables removed, TLS"
    overrides: [simulate.excitation.amplitude=0.005, lift=dedup]
  - name: full_model
    says: "design on the whole model, as the paper (nothing left to exclude)"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, design.uncontrollable=error]
  - name: paper_flying
    says: "hover trials at the paper's heading (zero): experiment=paper_flying"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, design.uncontrollable=error,
                evaluate.hover_recovery.random_heading=false]
  - name: flatness_feedforward
    says: "u_ref from flatness with the vehicle's parameters instead of from the model"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, design.uncontrollable=error,
                evaluate.hover_recovery.random_heading=false, controller.koopman_lqr.feedforward=flatness]
  - name: our_weights
    says: "our Q and R (design=improved) in place of the paper's 1e3 I and I"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, design=improved, design.uncontrollable=error,
                evaluate.hover_recovery.random_heading=false]
  - name: stronger_dither
    says: "dither 0.05 N held 5 steps (experiment=improved's level)"
    overrides: [identify=ls, simulate.excitation.amplitude=0.05, simulate.excitation.hold_steps=5,
                design.uncontrollable=error, evaluate.hover_recovery.random_heading=false]
  - name: headings_in_training
    says: "random-heading hover with constant-heading helices in training: the world-frame observables cannot serve them"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, design.uncontrollable=error,
                "simulate.train.yaw_modes=[zero,constant]"]
  - name: heading_frame
    says: "random-heading hover with the observables evaluated in the heading frame"
    overrides: [identify=ls, simulate.excitation.amplitude=0.005, design.uncontrollable=exclude, lift.frame=heading]

# @package _global_
# The paper's controller flying: an LQR designed on the paper's lifted model (its 35 observables,
# world frame, its Q = 1e3 I and R = I, on the full model), the same model that predicts. The
# smallest set of departures from experiment=paper measured to track 20 of 20 held-out helices and
# recover hover 100 / 100 with NRMSE at H = 150 below Table II in every group (docs/paper.md, "The
# ladder"; each departure is a rung there):
defaults:
  - override /simulate: paper
  - override /lift: paper
  - override /identify: ls      # TLS (the paper's Algorithm 1) lowers the rank to 18 of 33: 5.3 % NRMSE and a model no LQR flies
experiment: paper_flying
simulate:
  excitation:
    # Without dither the PD-tracked helices leave lifted modes at |lambda| ~ 1 that no input
    # reaches; 0.005 N (1 % of hover thrust) makes the model stabilisable, and larger dither costs
    # prediction accuracy on the undithered held-out helices (0.05 N, hold 5: velocity 5.1 %,
    # above Table II's 4.8 %).
    amplitude: 0.005
  test:
    n_per_case: 20     # 20 held-out helices
design:
  uncontrollable: error   # the paper's design on the whole model: with the dither nothing is left to exclude
evaluate:
  hover_recovery:
    # The paper flies heading zero only; its observables live in the world frame and are linear in
    # the quaternion, so a model of heading-zero flights does not know how a tilt accelerates the
    # vehicle at another heading (at random headings the same controller recovers 7 / 100,
    # docs/paper.md). The random-heading trials are a rung of the ladder.
    random_heading: false

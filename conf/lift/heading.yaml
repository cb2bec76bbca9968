# The symmetric lifting (docs/stages/lift.md): the dedup set (29 coordinates) evaluated in the frame
# of an anchor state that sits at its position and turns with its heading, so one model serves
# every heading and place.
defaults:
  - dedup
  - _self_
frame: heading
frame_window: 1000   # steps (10 s): training pairs are lifted in the frame of the state up to 10 s before

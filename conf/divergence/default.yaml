# When a closed-loop flight counts as diverged (the vehicle is lost, not merely off), in evaluate
# and stress (docs/stages/evaluate.md#divergence). A flight is stopped at the first step past any bound, and its
# record is kept up to there; a non-finite state, or |p|, |v|, |omega| past 1e3, always diverges.
position_error: 10.0     # m, distance from the reference position (2x-5x the flights' size and initial offsets)
tilt_deg: 90.0           # deg, angle between the body z axis (the thrust) and the reference's: past it the thrust pushes the wrong way
angular_velocity: 30.0   # rad/s, |omega|: a tumbling vehicle (the flights turn at < 5 rad/s, hover trials start at <= 4)

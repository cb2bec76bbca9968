"""All five stages in order in one process; each is skipped when its outputs are up to date.

``python -m stages.reproduce experiment=paper artifacts_dir=artifacts/paper`` is what
``make reproduce`` runs for each experiment.
"""

from __future__ import annotations

from stages import design, evaluate, identify, lift, simulate
from stages._runner import STAGE_ORDER, hydra_entry

BODIES = {
    "simulate": simulate.body, "lift": lift.body, "identify": identify.body,
    "design": design.body, "evaluate": evaluate.body,
}

main = hydra_entry(STAGE_ORDER, BODIES)

if __name__ == "__main__":
    main()

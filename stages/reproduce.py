"""All five stages in order in one process; each is skipped when its outputs are up to date.

``python -m stages.reproduce experiment=paper artifacts_dir=artifacts/paper`` is what
``make reproduce`` runs for each experiment.
"""

from __future__ import annotations

from stages import design, evaluate, identify, lift, simulate
from stages._runner import STAGE_ORDER, hydra_entry

MODULES = {"simulate": simulate, "lift": lift, "identify": identify, "design": design,
           "evaluate": evaluate}

main = hydra_entry(STAGE_ORDER, {n: m.body for n, m in MODULES.items()},
                   {n: m.configure for n, m in MODULES.items()})

if __name__ == "__main__":
    main()

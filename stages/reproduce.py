"""All five stages in order in one process; each is skipped when its outputs are up to date.

``python -m stages.reproduce experiment=paper artifacts_dir=artifacts/paper`` is what
``make reproduce`` runs for each experiment. When nothing has changed since its last successful
run (``stages._stamp``), it says so in milliseconds, before importing anything heavy.
"""

from __future__ import annotations

import sys

from stages import _stamp

if __name__ == "__main__" and _stamp.up_to_date(sys.argv[1:]):
    sys.exit(0)

from pathlib import Path  # noqa: E402

from stages import design, evaluate, identify, lift, simulate  # noqa: E402
from stages._runner import hydra_entry  # noqa: E402
from stages.config import STAGE_ORDER  # noqa: E402

MODULES = {"simulate": simulate, "lift": lift, "identify": identify, "design": design,
           "evaluate": evaluate}



def write_stamp(cfg: object) -> None:
    """After a run that left every stage up to date, while it still holds the folder: the stamp
    that lets the next identical command skip even the imports (for this command line only)."""
    argv = sys.argv[1:]
    root = _stamp.artifacts_dir_of(argv)
    if root is not None and root == Path(str(cfg.artifacts_dir)):  # type: ignore[attr-defined]
        _stamp.write(argv, [f"{stage}: up to date ({Path(root) / stage})" for stage in STAGE_ORDER])


_main = hydra_entry(STAGE_ORDER, {n: m.body for n, m in MODULES.items()},
                    {n: m.configure for n, m in MODULES.items()}, write_stamp)


def main() -> None:
    """Run the stages, then write the stamp (:func:`write_stamp`)."""
    _main()


main.task = _main.task  # type: ignore[attr-defined]

if __name__ == "__main__":
    main()

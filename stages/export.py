"""``export``: the flights of ``simulate/trajectories.npz`` as ROS 2 bags in MCAP.

Writes ``export/train.mcap`` and ``export/test.mcap`` (nav_msgs/Odometry on ``/odom``, motor
thrusts in N on ``/thrusts``, the vehicle as the bag's metadata; :func:`pipeline.ingest_ros2.bag_bytes`).
``python -m stages.ingest ingest=ros2 ingest.files=[.../train.mcap] ingest.test_files=[.../test.mcap]``
brings them back in (docs/ingest.md).
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline.errors import DataError
from pipeline.vehicle import VEHICLE_FIELDS
from stages._runner import StageRun, hydra_entry


def configure(run_cfg: DictConfig) -> None:
    """Nothing to check: the stage has no settings."""
    # The reader and writer need the optional `ingest` extra; say so before any stage runs.
    try:
        import pipeline.ingest_ros2  # noqa: F401
    except ImportError as exc:
        raise DataError(f"export needs the optional `ingest` extra (pip install -c requirements.lock "
                        f"-r requirements-ingest.lock): {exc}") from None


def body(run: StageRun) -> str:
    from pipeline.ingest_ros2 import bag_bytes

    data, _ = run.load_npz("simulate/trajectories.npz")
    record = json.loads(str(data["params"]))
    vehicle = {k: record.get(k) for k in VEHICLE_FIELDS}
    written = []
    for split in ("train", "test"):
        sel = np.flatnonzero(data["split"] == split)
        if sel.size:
            run.write_bytes(f"{split}.mcap", bag_bytes(data["t"], data["x"][sel], {"/thrusts": data["u"][sel]}, vehicle))
            written.append(f"{sel.size} {split}")
    return f"{' and '.join(written)} flights written as ROS 2 bags"


main = hydra_entry(("export",), {"export": body}, {"export": configure})

if __name__ == "__main__":
    main()

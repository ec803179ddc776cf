"""Where a stage's checkpoint lives in the job's working folder, checked before resuming."""

from __future__ import annotations

import logging
from pathlib import Path

from placeit.workers.checkpoints import (
    CheckpointError,
    read_checkpoint_header,
    remove_checkpoint,
    verify_checkpoint,
)

__all__ = ["stage_checkpoint_path", "usable_checkpoint"]

logger = logging.getLogger(__name__)


def stage_checkpoint_path(
    work_dir: Path | None, part: str, identity: str, *, verify: bool = False
) -> Path | None:
    """The checkpoint file of ``part`` in ``work_dir``, checked before it is resumed.

    A checkpoint that cannot be resumed — another job's, an older format's, damaged —
    is logged and deleted: the stage then starts over, which costs time, never
    correctness.

    Args:
        work_dir: the job's working folder (None: no checkpoints).
        part: the checkpoint's part name (``<part>.ckpt``; also its stage header).
        identity: the job identity the checkpoint must belong to.
        verify: also check a search checkpoint's log segments (sizes, sha256).

    Returns:
        The path (the file may not exist), or None without a working folder.
    """
    if work_dir is None:
        return None
    path = Path(work_dir).absolute() / f"{part}.ckpt"
    return usable_checkpoint(path, part, identity, verify=verify)


def usable_checkpoint(path: Path, stage: str, identity: str, *, verify: bool = True) -> Path:
    """``path`` once a checkpoint there that cannot be resumed is discarded (logged).

    ``verify``: also check a search checkpoint's log segments (sizes, sha256).
    """
    if not path.exists():
        return path
    try:
        header = read_checkpoint_header(path)
        job = header.get("job")
        if header.get("stage") != stage or job != identity:
            raise CheckpointError(f"{path} belongs to {header.get('stage')} of job {job}")
        if verify:
            verify_checkpoint(path)
    except (CheckpointError, OSError) as exc:
        logger.warning(
            "checkpoint discarded",
            extra={"action": "checkpoint_discarded", "path": str(path), "reason": str(exc)},
        )
        remove_checkpoint(path)
    return path

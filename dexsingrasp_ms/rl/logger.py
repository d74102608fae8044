"""TensorBoard scalars (``torch.utils.tensorboard``; needs the ``tensorboard`` package)."""

from __future__ import annotations

from pathlib import Path


class Logger:
    """``log({tag: value}, step)`` into TensorBoard event files under ``log_dir``.

    ``purge_step``: on resume, events at or after this step from the interrupted run are dropped,
    so a curve has no duplicated segment."""

    def __init__(self, log_dir: str | Path, purge_step: int | None = None):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(log_dir), purge_step=purge_step)

    def log(self, scalars: dict[str, float], step: int) -> None:
        for tag, value in scalars.items():
            self.writer.add_scalar(tag, float(value), step)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()

"""CSV and TensorBoard logs of a fine-tuning run, truncated consistently on resume.

``train_log.csv``: step, loss (mean over the window), lr, grad_norm, samples_per_s,
data_wait_frac (share of step wall time spent waiting for the next batch).
``val_log.csv``: step, val_loss, val_action_mse. TensorBoard event files go to ``tb/``.
"""

from __future__ import annotations

import csv
from pathlib import Path

TRAIN_FIELDS = ("step", "loss", "lr", "grad_norm", "samples_per_s", "data_wait_frac")
VAL_FIELDS = ("step", "val_loss", "val_action_mse")
TRAIN_CSV = "train_log.csv"
VAL_CSV = "val_log.csv"


def read_csv(path: Path) -> list[dict[str, float]]:
    """Rows of a log CSV as floats (empty when the file does not exist)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _truncate(path: Path, fields: tuple[str, ...], max_step: int) -> None:
    """Keep the header and the rows with step <= max_step (rows a killed run wrote after its checkpoint go)."""
    rows = [r for r in read_csv(path) if r["step"] <= max_step]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for r in rows:
            w.writerow([_fmt(r[k]) for k in fields])


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(float(v))


class RunLogger:
    """Appends rows to the CSVs and TensorBoard; a no-op on non-main processes."""

    def __init__(self, out: Path, start_step: int, enabled: bool = True) -> None:
        self.enabled = enabled
        if not enabled:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.paths = {"train": out / TRAIN_CSV, "val": out / VAL_CSV}
        for key, fields in (("train", TRAIN_FIELDS), ("val", VAL_FIELDS)):
            _truncate(self.paths[key], fields, start_step)
        self.files = {k: p.open("a", newline="") for k, p in self.paths.items()}
        self.writers = {k: csv.writer(f) for k, f in self.files.items()}
        from torch.utils.tensorboard import SummaryWriter

        self.tb = SummaryWriter(str(out / "tb"), purge_step=start_step + 1 if start_step else None)

    def train(self, step: int, window: list[tuple[float, float, float]], lr: float, grad_norm: float,
              samples_per_step: int) -> tuple[float, float, float]:
        """Log one window of (loss, step time [s], data wait [s]); returns (loss, samples/s, wait share)."""
        loss = sum(w[0] for w in window) / len(window)
        t = sum(w[1] for w in window)
        wait = sum(w[2] for w in window)
        sps = samples_per_step * len(window) / t if t > 0 else 0.0
        frac = wait / t if t > 0 else 0.0
        if self.enabled:
            self._row("train", (step, loss, lr, grad_norm, sps, frac))
            for k, v in (("loss", loss), ("lr", lr), ("grad_norm", grad_norm), ("samples_per_s", sps),
                         ("data_wait_frac", frac)):
                self.tb.add_scalar(f"train/{k}", v, step)
        return loss, sps, frac

    def val(self, step: int, val_loss: float, val_action_mse: float) -> None:
        if self.enabled:
            self._row("val", (step, val_loss, val_action_mse))
            self.tb.add_scalar("val/loss", val_loss, step)
            self.tb.add_scalar("val/action_mse", val_action_mse, step)

    def _row(self, key: str, values: tuple[float, ...]) -> None:
        self.writers[key].writerow([_fmt(v) for v in values])
        self.files[key].flush()

    def close(self) -> None:
        if self.enabled:
            for f in self.files.values():
                f.close()
            self.tb.close()

"""The training loop: Adam, annealing, logging, checkpoints, exact resume.

Read top to bottom: batches are a deterministic function of (seed, step), all
other randomness comes from torch's global RNG whose state is checkpointed, so
a run killed at any moment and resumed from its last checkpoint ends with the
same weights as an uninterrupted run. SIGINT (Ctrl-C) and SIGTERM (a scheduler) stop the
loop at the next step boundary, checkpoint there and raise a `TrainingError`, so an
interrupted run resumes exactly too; a second signal interrupts at once, keeping the last
checkpoint (never a half-done step).

Progress goes to a tqdm bar on a terminal and, in a log (stderr not a terminal), to one line
per `LineProgress.EVERY` percent (`progress_bar`).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Literal, Protocol

import numpy as np
import torch

from demospace.config import require
from demospace.data.augment import timing_noise
from demospace.errors import CheckpointError, TrainingError
from demospace.io_atomic import previous_folder
from demospace.models.base import LatentModel
from demospace.progress import progress_bar
from demospace.training import checkpoint as ckpt
from demospace.training.schedules import annealed_weights
from demospace.training.sinks import JsonlLog, Sink, open_sinks


@dataclass
class TrainConfig:
    """Optimisation settings; defaults follow the dissertation (A.10.1)."""

    epochs: int = 100
    #: total optimiser steps; overrides `epochs` when set
    steps: int | None = None
    batch_size: int = 64
    lr: float = 1e-4
    seed: int = 0
    #: loss weight name -> number of steps over which it rises linearly from 0
    anneal: dict[str, int] = field(default_factory=dict)
    grad_clip: float | None = None
    #: eta of the A.9 timing-noise augmentation (0 = off); a run config that leaves it out gets
    #: its family's `default_timing_noise` (0.1 for TimewarpVAE, `parse_run_config`)
    timing_noise: float = 0.0
    checkpoint_every: int = 500
    log_every: int = 1
    #: run the validation callback every this many steps (0 = only at the end)
    eval_every: int = 0
    #: torch intra-op threads; 1 is robust when other work shares the cores, 2 is ~1.4x faster on an idle 2-core CPU
    threads: int | None = 1
    #: stop (and checkpoint) after this much wall time in one invocation (--resume continues)
    max_minutes: float | None = None
    tensorboard: bool = True
    progress: bool = True
    #: "epoch": a fresh permutation per epoch; "independent": every batch is drawn uniformly
    #: (with replacement) from the whole set, seeded by (seed, step) (A.13's independent batches)
    sampling: Literal["epoch", "independent"] = "epoch"

    def check(self) -> None:
        require(self.epochs >= 1, "epochs", f"must be >= 1, got {self.epochs}.")
        require(0 <= self.seed <= 2**63 - 1, "seed", f"must be in 0..2**63-1, got {self.seed}.")
        require(self.steps is None or self.steps >= 1, "steps", f"must be >= 1, got {self.steps}.")
        require(self.batch_size >= 1, "batch_size", f"must be >= 1, got {self.batch_size}.")
        require(self.lr > 0 and math.isfinite(self.lr), "lr", f"must be > 0, got {self.lr}.")
        require(self.grad_clip is None or self.grad_clip > 0, "grad_clip", "must be > 0 or null.")
        require(self.timing_noise >= 0, "timing_noise", "must be >= 0.")
        require(self.checkpoint_every >= 1, "checkpoint_every", "must be >= 1.")
        require(self.log_every >= 1, "log_every", "must be >= 1.")
        require(self.eval_every >= 0, "eval_every", "must be >= 0.")
        require(self.threads is None or self.threads >= 1, "threads", "must be >= 1 or null.")
        require(self.max_minutes is None or self.max_minutes > 0, "max_minutes", "must be > 0.")
        for k, v in self.anneal.items():
            require(v >= 0, f"anneal.{k}", f"must be a number of steps >= 0, got {v}.")


def steps_per_epoch(n: int, batch_size: int) -> int:
    return max(1, math.ceil(n / batch_size))


def batch_indices(step: int, n: int, batch_size: int, seed: int) -> torch.Tensor:
    """Indices of the batch at `step`: a fresh permutation per epoch, seeded by (seed, epoch)."""
    spe = steps_per_epoch(n, batch_size)
    epoch, j = divmod(step, spe)
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    perm = torch.randperm(n, generator=g)
    return perm[j * batch_size:(j + 1) * batch_size]


def independent_batch_indices(step: int, n: int, batch_size: int, seed: int) -> torch.Tensor:
    """Indices of the batch at `step` drawn uniformly with replacement, seeded by (seed, step):
    no epochs, and a resumed run draws the same batches."""
    mixed = np.random.SeedSequence([seed & 0xFFFF_FFFF_FFFF_FFFF, step]).generate_state(1, np.uint64)[0]
    g = torch.Generator().manual_seed(int(mixed))
    return torch.randint(n, (batch_size,), generator=g)


def resume_checkpoint(folder: Path) -> Path | None:
    """The checkpoint a resumed run continues from (None: there is none); a ``checkpoint/``
    folder without its state file is refused, since training would silently restart at step 0."""
    found = ckpt.find_checkpoint(folder)
    if found is None:
        for where in (Path(folder) / ckpt.CHECKPOINT, previous_folder(Path(folder) / ckpt.CHECKPOINT)):
            if where.exists():
                raise CheckpointError(f"{where / 'state.json'}: missing, so the checkpoint in {where} cannot be "
                                      "resumed (it is incomplete or not ours). Restore it, or pass --new-run to "
                                      "train again from scratch.")
    return found


def _postfix(values: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in values.items() if k != "grad_norm")


class StopSignals:
    """While active (in the main thread), SIGINT and SIGTERM only set `received` (the signal's
    name): the training loop stops at the next step boundary. A second signal raises
    KeyboardInterrupt at once. A signal the process ignores (SIG_IGN) stays ignored."""

    def __init__(self) -> None:
        self.received: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signal.Signals(signum).name

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


class Batches(Protocol):
    """What the trainer draws batches from: a tensor, or any object with len() and tensor indexing
    (e.g. `demospace.images.data.ImageArray`, which stores images as bytes)."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: torch.Tensor) -> torch.Tensor: ...


class Trainer:
    """Trains one `LatentModel` on normalised trajectories (or images), writing into `folder`.

    A model whose `auxiliary_optimizer()` returns (params, Adam kwargs) gets a second Adam for
    those params (e.g. FactorVAE's discriminator): the main Adam leaves them out, and after each
    main step the trainer backpropagates `model.auxiliary_loss(batch)["loss"]` and steps it.
    """

    def __init__(self, model: LatentModel, train_x: torch.Tensor | Batches, config: TrainConfig,
                 folder: Path, evaluate: Callable[[LatentModel], dict[str, float]] | None = None,
                 on_checkpoint: Callable[[], None] | None = None, sink: Sink | None = None) -> None:
        for name in config.anneal:
            if name not in model.annealable:
                raise TrainingError(f"train.anneal.{name}: {model.family} has no annealable weight "
                                    f"{name!r}; annealable: {list(model.annealable) or 'none'}.")
        self.model, self.x, self.cfg, self.folder = model, train_x, config, Path(folder)
        self.evaluate, self.on_checkpoint = evaluate, on_checkpoint
        #: where the metric records go beside log.jsonl (default: TensorBoard and the configured trackers)
        self.sink = sink
        self.total = config.steps or config.epochs * steps_per_epoch(len(train_x), config.batch_size)
        aux = model.auxiliary_optimizer()
        if aux is not None:
            aux_params, aux_kwargs = aux
            aux_ids = {id(p) for p in aux_params}
            self.main_params = [p for p in model.parameters() if id(p) not in aux_ids]
            self.aux_opt: torch.optim.Optimizer | None = torch.optim.Adam(aux_params, **aux_kwargs)
        else:
            self.main_params = list(model.parameters())
            self.aux_opt = None
        self.opt = torch.optim.Adam(self.main_params, lr=config.lr)
        self.targets = {k: float(getattr(model.config, k)) for k in config.anneal}
        self.elapsed = 0.0

    def _save(self, step: int, last_terms: dict[str, float], status: str) -> None:
        ckpt.save_checkpoint(self.folder, self.model, self.opt,
                             {"step": step, "total_steps": self.total, "status": status,
                              "elapsed": self.elapsed, "last_terms": last_terms}, aux_opt=self.aux_opt)
        if self.on_checkpoint is not None:
            self.on_checkpoint()

    def fit(self, resume: bool = False) -> dict[str, Any]:
        """Train to `total` steps (or the time budget); return a summary dict.

        SIGINT / SIGTERM stop at the next step boundary with a checkpoint and a `TrainingError`;
        a second one raises KeyboardInterrupt at once, keeping the last checkpoint."""
        cfg = self.cfg
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        start = 0
        found = resume_checkpoint(self.folder) if resume else None
        resumed_time = 0.0
        if found is not None:
            state = ckpt.load_checkpoint(found, self.model, self.opt, self.aux_opt)
            start, resumed_time = int(state["step"]), float(state.get("elapsed", 0.0))
        else:
            torch.manual_seed(cfg.seed)
        log = JsonlLog(self.folder / ckpt.LOG, resume_step=start if found else None)
        tb = self.sink if self.sink is not None else open_sinks(self.folder, tensorboard=cfg.tensorboard)
        t0, last, status = time.perf_counter(), {}, "finished"
        bar = progress_bar(self.total, initial=start, desc=f"train {self.model.family}", unit="step",
                           enabled=cfg.progress, mininterval=0.5)
        self.model.train()
        step = start
        with StopSignals() as stop:
            try:
                while step < self.total:
                    if stop.received is not None:  # at a step boundary: the checkpoint below is exact
                        status = "interrupted"
                        break
                    # the budget is per invocation, so a run stopped by it continues when resumed
                    if cfg.max_minutes is not None and time.perf_counter() - t0 > 60 * cfg.max_minutes:
                        status = "stopped: time budget"
                        break
                    last = self._step(step)
                    step += 1
                    record = {"step": step, "time": round(time.perf_counter() - t0 + resumed_time, 3), **last}
                    if self.evaluate is not None and cfg.eval_every and step % cfg.eval_every == 0:
                        record.update(self._evaluate(self.evaluate))
                    if step % cfg.log_every == 0 or step == self.total:
                        log.write(record)
                        tb.write(record)
                    bar.update(1)
                    if step % 10 == 0 or step == self.total:
                        bar.set_postfix_str(_postfix(last), refresh=False)
                    if step % cfg.checkpoint_every == 0 and step < self.total:
                        log.flush()
                        self.elapsed = time.perf_counter() - t0 + resumed_time
                        self._save(step, last, "running")
            finally:  # a KeyboardInterrupt here came mid-step: the last checkpoint is kept as it is
                bar.close()
                log.close()
                if self.sink is None:
                    tb.close()
            self.elapsed = time.perf_counter() - t0 + resumed_time
            self._save(step, last, status)
        self.model.eval()
        summary = {"steps": step, "total_steps": self.total, "status": status,
                   "seconds": self.elapsed, "final_terms": last}
        if status == "interrupted":
            raise TrainingError(f"training stopped by {stop.received} at step {step}/{self.total}; checkpoint "
                                f"saved in {self.folder}. Resume with --resume.")
        return summary

    def _evaluate(self, evaluate: Callable[[LatentModel], dict[str, float]]) -> dict[str, float]:
        self.model.eval()
        with torch.no_grad():
            out = evaluate(self.model)
        self.model.train()
        return out

    def _check_finite(self, values: dict[str, float], step: int) -> None:
        for k, v in values.items():
            if not math.isfinite(v):
                found = ckpt.find_checkpoint(self.folder)
                kept = (f"the last good checkpoint is kept in {found}" if found is not None
                        else "no checkpoint was written yet")
                raise TrainingError(f"loss term {k!r} is {v} at step {step + 1}; {kept}. Try a "
                                    "lower learning rate (train.lr) or train.grad_clip.")

    def _step(self, step: int) -> dict[str, float]:
        cfg = self.cfg
        pick = independent_batch_indices if cfg.sampling == "independent" else batch_indices
        x = self.x[pick(step, len(self.x), cfg.batch_size, cfg.seed)]
        if cfg.timing_noise > 0:
            x = timing_noise(x, cfg.timing_noise)
        weights = annealed_weights(step, self.targets, cfg.anneal)
        terms = self.model.loss({"x": x}, weights)
        values = {k: float(v.detach()) for k, v in terms.items()}
        self._check_finite(values, step)
        self.opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        norm = torch.nn.utils.clip_grad_norm_(self.main_params,
                                              cfg.grad_clip if cfg.grad_clip else float("inf"))
        if not torch.isfinite(norm):
            raise TrainingError(f"the gradient is {float(norm)} at step {step + 1} (loss terms "
                                f"{values}); weights were not updated. Try a lower train.lr or "
                                "train.grad_clip.")
        self.opt.step()
        values["grad_norm"] = float(norm)
        if self.aux_opt is not None:
            values.update(self._aux_step(self.aux_opt, x, step))
        values.update({f"w_{k}": v for k, v in weights.items()})
        return values

    def _aux_step(self, aux_opt: torch.optim.Optimizer, x: torch.Tensor, step: int) -> dict[str, float]:
        """One step of the auxiliary optimiser `aux_opt` on the same batch, after the main step."""
        aux_opt.zero_grad(set_to_none=True)
        terms = self.model.auxiliary_loss({"x": x})
        values = {f"aux_{k}": float(v.detach()) for k, v in terms.items()}
        self._check_finite(values, step)
        terms["loss"].backward()
        aux_opt.step()
        return values

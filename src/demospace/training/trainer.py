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

Devices: the model and the whole training set move to `train.device` once (the fork set is a
few MB; image sets stored as bytes are a few GB at most), so a step copies nothing between
host and device; batch indices are drawn on the CPU from the seeded generators, so the
batches are the same on every device. `train.precision: bf16` runs the loss under autocast,
`train.compile: true` compiles the model's loss with torch.compile; both are off by default.
"""

from __future__ import annotations

import math
import signal
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Literal, Protocol, cast

import numpy as np
import torch

from demospace.config import require
from demospace.data.augment import timing_noise
from demospace.device import check_device_name, resolve_device, wide_float
from demospace.errors import CheckpointError, TrainingError
from demospace.io_atomic import previous_folder
from demospace.models.base import LatentModel
from demospace.progress import progress_bar
from demospace.training import checkpoint as ckpt
from demospace.training.averaging import WeightAverage
from demospace.training.cpu_memory import keep_freed_memory
from demospace.training.param_groups import lr_scaled_groups
from demospace.training.schedules import annealed_weights, lr_factor
from demospace.training.sinks import JsonlLog, Sink, open_sinks


@dataclass
class TrainConfig:
    """Optimisation settings; defaults follow the dissertation (A.10.1)."""

    epochs: int = 100
    #: total optimiser steps; overrides `epochs` when set
    steps: int | None = None
    batch_size: int = 64
    lr: float = 1e-4
    #: module path -> multiplier of train.lr for its parameters (e.g. {decoder.T: 10}, or on the command
    #: line `--set train.lr_scale.decoder.T=10`; nested paths as one mapping: `--set 'train.lr_scale={decoder:
    #: 2, decoder.T: 5}'`); the others get 1; the longest matching path wins (`param_groups`)
    lr_scale: dict[str, float] = field(default_factory=dict)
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
    #: auto (CUDA when available, else CPU), cpu, cuda, cuda:N, mps; resuming on another device is
    #: allowed (bit-exact resume is promised on the same device only)
    device: str = "auto"
    #: fp32, or bf16 autocast for the forward pass and loss (weights and Adam stay fp32); for GPUs: on a
    #: CPU without bf16 instructions (AVX2 only) it measured 8-10x slower (docs/BENCHMARKS.md)
    precision: Literal["fp32", "bf16"] = "fp32"
    #: compile the model's loss with torch.compile (the first steps are slow while it compiles)
    compile: bool = False
    #: a named preset of the schedule keys (lr, steps, the ones below...), written over the config file's:
    #: "dissertation" (A.10.1's schedule, the default, for reproductions) or "fast" (`recipes.RECIPES`)
    recipe: Literal["dissertation", "fast"] = "dissertation"
    #: "constant" (train.lr throughout) or "onecycle" (warm-up to train.lr, cosine decay to lr * min_lr_ratio)
    lr_schedule: Literal["constant", "onecycle"] = "constant"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.0
    #: stop when the validation score (the first value `evaluate` returns, lower is better) has not
    #: improved for this many evaluations (every eval_every steps); 0 = off. When on, the folder's
    #: weights are those of the best evaluation so far (the checkpoint keeps the current ones)
    early_stopping: int = 0
    #: decay of an exponential moving average of the weights (0 = off; e.g. 0.99): when on, the
    #: validation score, early stopping and the saved model use the average (`averaging.WeightAverage`)
    ema_decay: float = 0.0
    #: the main optimiser's Adam second-moment decay (torch's default 0.999; lower adapts faster to a sudden
    #: rise of the gradients). A model's auxiliary optimiser (FactorVAE's discriminator) keeps its own
    adam_beta2: float = 0.999
    #: training on a CPU, keep freed memory in the process for the next step instead of returning it to the
    #: OS and faulting it in again (glibc only; the image VAE's step 4-17% faster, `cpu_memory`)
    keep_cpu_memory: bool = True

    def check(self) -> None:
        require(self.epochs >= 1, "epochs", f"must be >= 1, got {self.epochs}.")
        require(0 <= self.seed <= 2**63 - 1, "seed", f"must be in 0..2**63-1, got {self.seed}.")
        require(self.steps is None or self.steps >= 1, "steps", f"must be >= 1, got {self.steps}.")
        require(1 <= self.batch_size <= MAX_BATCH, "batch_size",
                f"must be from 1 to {MAX_BATCH:,}, got {self.batch_size}.")
        require(self.lr > 0 and math.isfinite(self.lr), "lr", f"must be > 0, got {self.lr}.")
        for k, v in self.lr_scale.items():
            number = isinstance(v, int | float) and not isinstance(v, bool)
            require(bool(k) and number and v > 0 and math.isfinite(v), f"lr_scale.{k}",
                    f"must be a module path with a multiplier > 0, got {k!r}: {v!r}.")
        require(self.grad_clip is None or self.grad_clip > 0, "grad_clip", "must be > 0 or null.")
        require(self.timing_noise >= 0 and math.isfinite(self.timing_noise), "timing_noise",
                f"must be a finite number >= 0, got {self.timing_noise}.")
        require(self.checkpoint_every >= 1, "checkpoint_every", "must be >= 1.")
        require(self.log_every >= 1, "log_every", "must be >= 1.")
        require(self.eval_every >= 0, "eval_every", "must be >= 0.")
        require(self.threads is None or 1 <= self.threads <= MAX_THREADS, "threads",
                f"must be from 1 to {MAX_THREADS} or null, got {self.threads}.")
        require(self.max_minutes is None or self.max_minutes > 0, "max_minutes", "must be > 0.")
        for k, v in self.anneal.items():
            require(v >= 0, f"anneal.{k}", f"must be a number of steps >= 0, got {v}.")
        check_device_name(self.device, "device")
        require(self.warmup_steps >= 0, "warmup_steps", f"must be >= 0, got {self.warmup_steps}.")
        require(0 <= self.min_lr_ratio <= 1, "min_lr_ratio", f"must be in [0, 1], got {self.min_lr_ratio}.")
        require(0 <= self.ema_decay < 1, "ema_decay", f"must be in [0, 1) (0 = off), got {self.ema_decay}.")
        require(0 < self.adam_beta2 < 1, "adam_beta2", f"must be in (0, 1), got {self.adam_beta2}.")
        require(self.early_stopping >= 0, "early_stopping", f"must be >= 0 evaluations, got {self.early_stopping}.")
        require(self.early_stopping == 0 or self.eval_every > 0, "early_stopping",
                "needs validation scores: set train.eval_every (and data.val_fraction > 0).")


#: the largest `train.batch_size` (batches are drawn at once; an independent draw of more rows than this is
#: a typo, not a batch)
MAX_BATCH = 1_000_000
#: the most torch threads `train.threads` may ask for (torch takes an int; far beyond any CPU's cores)
MAX_THREADS = 1024
#: the training status of a run that early stopping ended (`TrainConfig.early_stopping`)
EARLY_STOP = "stopped: early stopping"
#: a step whose loss exceeds this many times the median of the `DIVERGENCE_WINDOW` steps before it marks
#: the run as diverged (recorded as `diverged` in the summary and metrics.json, and warned about)
DIVERGENCE_FACTOR = 100.0
DIVERGENCE_WINDOW = 100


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
    (e.g. `demospace.images.data.ImageArray`, which stores images as bytes). One that also has
    ``to(device)`` is moved to the training device once; others are indexed where they are and
    each batch is moved."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: torch.Tensor) -> torch.Tensor: ...


#: device types with torch's fused (single-kernel) Adam
FUSED_ADAM_DEVICES = frozenset({"cpu", "cuda", "mps", "xpu"})


def adam(params: list[torch.nn.Parameter] | list[dict[str, Any]], **kwargs: Any) -> torch.optim.Adam:
    """Adam, fused into one kernel where the device has one: on this CPU its update is 3-4.5x faster
    than the multi-tensor version's, 3-8 % of a training step (docs/BENCHMARKS.md, "fused Adam");
    on a GPU it also saves kernel launches. Elsewhere (the `meta` device of the device tests) it is
    the multi-tensor default. The update rule is the same, so results agree to float rounding
    (about 1e-7 after 50 steps), not bit for bit."""
    flat = [p for g in params for p in g["params"]] if params and isinstance(params[0], dict) else params
    fused = bool(flat) and all(p.device.type in FUSED_ADAM_DEVICES and p.is_floating_point()
                               for p in cast(list[torch.nn.Parameter], flat))
    if fused:
        kwargs = {**kwargs, "fused": True}
    opt = torch.optim.Adam(params, **kwargs)
    if fused:  # the fused kernel leaves the parameters' versions as they were: bump them, as any in-place update does
        opt.register_step_post_hook(_bump_versions)
    return opt


def _bump_versions(opt: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
    """Mark every parameter of `opt` as changed in place (autograd's version counter), so that a graph
    saved before the step refuses to backpropagate, and caches keyed on versions see the new weights."""
    torch.autograd.graph.increment_version([p for group in opt.param_groups for p in group["params"]])


def on_device(x: torch.Tensor | Batches, device: torch.device) -> torch.Tensor | Batches:
    """`x` moved to `device` when it can move (a tensor, or batches with ``to``), else `x`."""
    mover = getattr(x, "to", None)
    return mover(device) if callable(mover) else x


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
        self.device = resolve_device(config.device, "train.device")
        self.model, self.cfg, self.folder = model.to(self.device), config, Path(folder)
        self.x = on_device(train_x, self.device)
        self.evaluate, self.on_checkpoint = evaluate, on_checkpoint
        #: where the metric records go beside log.jsonl (default: TensorBoard and the configured trackers)
        self.sink = sink
        self.total = config.steps or config.epochs * steps_per_epoch(len(train_x), config.batch_size)
        aux = model.auxiliary_optimizer()
        if aux is not None:
            aux_params, aux_kwargs = aux
            aux_ids = {id(p) for p in aux_params}
            self.main_params = [p for p in model.parameters() if id(p) not in aux_ids]
            self.aux_opt: torch.optim.Optimizer | None = adam(list(aux_params), **aux_kwargs)
        else:
            self.main_params = list(model.parameters())
            self.aux_opt = None
        try:
            groups = lr_scaled_groups(model, self.main_params, config.lr_scale)
        except ValueError as exc:
            raise TrainingError(f"train.lr_scale: {exc}") from None
        self.opt = adam(groups, lr=config.lr, betas=(0.9, config.adam_beta2))
        self.average = WeightAverage(self.model, config.ema_decay) if config.ema_decay > 0 else None
        self.targets = {k: float(getattr(model.config, k)) for k in config.anneal}
        self.elapsed = 0.0
        #: early stopping: the best validation score so far and evaluations since it (checkpointed)
        self.best: float | None = None
        self.since_best = 0
        #: with early stopping on: the saved weights at the best evaluation, and its step (checkpointed)
        self.best_weights: dict[str, torch.Tensor] | None = None
        self.best_step: int | None = None
        #: the first sign of divergence (`DIVERGENCE_FACTOR`; checkpointed) and the recent losses it is judged on
        self.diverged: dict[str, float] | None = None
        self.recent: deque[float] = deque(maxlen=DIVERGENCE_WINDOW)
        self.loss_fn = torch.compile(model.loss) if config.compile else model.loss

    def _save(self, step: int, last_terms: dict[str, float], status: str) -> None:
        ckpt.save_checkpoint(self.folder, self.model, self.opt,
                             {"step": step, "total_steps": self.total, "status": status,
                              "elapsed": self.elapsed, "last_terms": last_terms,
                              "best_val": self.best, "best_step": self.best_step,
                              "evals_since_best": self.since_best, "diverged": self.diverged},
                             aux_opt=self.aux_opt,
                             average=self.average, best=self.best_weights)
        if self.on_checkpoint is not None:
            self.on_checkpoint()

    def fit(self, resume: bool = False) -> dict[str, Any]:
        """Train to `total` steps (or the time budget); return a summary dict. Afterwards the model
        holds the weights the folder saved: the best evaluation's with early stopping on, else the
        last step's (the weight average's, with train.ema_decay).

        SIGINT / SIGTERM stop at the next step boundary with a checkpoint and a `TrainingError`;
        a second one raises KeyboardInterrupt at once, keeping the last checkpoint."""
        cfg = self.cfg
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        start = 0
        found = resume_checkpoint(self.folder) if resume else None
        resumed_time = 0.0
        if found is not None:
            state = ckpt.load_checkpoint(found, self.model, self.opt, self.aux_opt, self.average)  # checked
            start, resumed_time = int(state["step"]), float(state.get("elapsed") or 0.0)
            best = state.get("best_val")
            self.best = None if best is None else float(best)
            self.since_best = int(state.get("evals_since_best") or 0)
            self.diverged = state.get("diverged")
            if cfg.early_stopping > 0 and (found / ckpt.BEST).is_file():
                self.best_weights = ckpt.load_tensors(found / ckpt.BEST)
                ckpt.check_tensors(self.model, self.best_weights, found / ckpt.BEST)
                self.best_step = state.get("best_step")
        else:
            torch.manual_seed(cfg.seed)
        log = JsonlLog(self.folder / ckpt.LOG, resume_step=start if found else None)
        tb = self.sink if self.sink is not None else open_sinks(self.folder, tensorboard=cfg.tensorboard)
        t0, last, status = time.perf_counter(), {}, "finished"
        bar = progress_bar(self.total, initial=start, desc=f"train {self.model.family}", unit="step",
                           enabled=cfg.progress, mininterval=0.5)
        self.model.train()
        step = start
        with StopSignals() as stop, keep_freed_memory(cfg.keep_cpu_memory and self.device.type == "cpu"):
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
                    self._watch(step, last["loss"])
                    record = {"step": step, "time": round(time.perf_counter() - t0 + resumed_time, 3), **last}
                    stop_early = False
                    if self.evaluate is not None and cfg.eval_every and step % cfg.eval_every == 0:
                        scores = self._evaluate(self.evaluate)
                        record.update(scores)
                        stop_early = self._no_better(scores, step)
                    if step % cfg.log_every == 0 or step == self.total:
                        log.write(record)
                        tb.write(record)
                    bar.update(1)
                    if step % 10 == 0 or step == self.total:
                        bar.set_postfix_str(_postfix(last), refresh=False)
                    if stop_early:
                        status = EARLY_STOP
                        break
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
        # the model the folder saved (the checkpoint keeps the raw weights)
        if self.best_weights is not None:
            self.model.load_state_dict(self.best_weights)
        elif self.average is not None:
            self.model.load_state_dict(self.average.state_dict())
        self.model.eval()
        summary = {"steps": step, "total_steps": self.total, "status": status,
                   "seconds": self.elapsed, "final_terms": last}
        if self.best_weights is not None:
            summary["saved_weights"] = f"best validation, step {self.best_step}"
        elif self.average is not None:
            summary["saved_weights"] = f"weight average, step {step}"
        if self.diverged is not None:
            summary["diverged"] = self.diverged
        if status == "interrupted":
            raise TrainingError(f"training stopped by {stop.received} at step {step}/{self.total}; checkpoint "
                                f"saved in {self.folder}. Resume with --resume.")
        return summary

    def _watch(self, step: int, loss: float) -> None:
        """Record the first step whose loss jumps above `DIVERGENCE_FACTOR` times the median of the steps
        before it (a run that diverged: its later weights are not a result; see `model_report`). The
        window of recent losses is not checkpointed: after a resume the watch starts again once it holds
        `DIVERGENCE_WINDOW // 5` steps."""
        if self.diverged is None and len(self.recent) >= DIVERGENCE_WINDOW // 5:
            median = statistics.median(self.recent)
            if median > 0 and loss > DIVERGENCE_FACTOR * median:
                self.diverged = {"step": step, "loss": loss, "median_before": median}
        self.recent.append(loss)

    def _no_better(self, scores: Mapping[str, float], step: int) -> bool:
        """Track the validation score (the first one `evaluate` returns, lower is better), keeping the
        best evaluation's weights when early stopping is on; True when it is on and the score has not
        improved for `early_stopping` evaluations."""
        if not scores:
            return False
        value = float(next(iter(scores.values())))
        if math.isfinite(value) and (self.best is None or value < self.best):  # a NaN score is never the best
            self.best, self.since_best = value, 0
            if self.cfg.early_stopping > 0:
                saved = self.model if self.average is None else self.average.module
                self.best_weights = {k: v.detach().clone() for k, v in saved.state_dict().items()}
                self.best_step = step
        else:
            self.since_best += 1
        return self.cfg.early_stopping > 0 and self.since_best >= self.cfg.early_stopping

    def _evaluate(self, evaluate: Callable[[LatentModel], dict[str, float]]) -> dict[str, float]:
        """`evaluate` of the model the run would save now: the weight average when there is one."""
        if self.average is not None:
            with torch.no_grad():
                return evaluate(cast(LatentModel, self.average.module))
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

    def _batch(self, step: int) -> torch.Tensor:
        """The training batch of `step` on the training device (indices drawn on the CPU)."""
        cfg = self.cfg
        pick = independent_batch_indices if cfg.sampling == "independent" else batch_indices
        idx = pick(step, len(self.x), cfg.batch_size, cfg.seed)
        where = getattr(self.x, "device", None)  # batches without a device are indexed on the CPU
        return self.x[idx if where is None else idx.to(where)].to(self.device, non_blocking=True)

    def _step(self, step: int) -> dict[str, float]:
        cfg = self.cfg
        x = self._batch(step)
        if cfg.timing_noise > 0:
            x = timing_noise(x, cfg.timing_noise)
        weights = annealed_weights(step, self.targets, cfg.anneal)
        lr = cfg.lr * lr_factor(step, self.total, cfg.lr_schedule, cfg.warmup_steps, cfg.min_lr_ratio)
        for group in self.opt.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=cfg.precision == "bf16"):
            terms = self.loss_fn({"x": x}, weights)
        values = scalars(terms)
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
        if self.average is not None:
            self.average.update(self.model)
        values["grad_norm"] = float(norm)
        if self.aux_opt is not None:
            values.update(self._aux_step(self.aux_opt, x, step))
        values.update({f"w_{k}": v for k, v in weights.items()})
        if cfg.lr_schedule != "constant":
            values["lr"] = lr
        return values

    def _aux_step(self, aux_opt: torch.optim.Optimizer, x: torch.Tensor, step: int) -> dict[str, float]:
        """One step of the auxiliary optimiser `aux_opt` on the same batch, after the main step."""
        aux_opt.zero_grad(set_to_none=True)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16"):
            terms = self.model.auxiliary_loss({"x": x})
        values = {f"aux_{k}": v for k, v in scalars(terms).items()}
        self._check_finite(values, step)
        terms["loss"].backward()
        aux_opt.step()
        return values


def scalars(terms: Mapping[str, torch.Tensor]) -> dict[str, float]:
    """Loss terms as Python floats, copied from the device in one transfer (one sync per step)."""
    values = torch.stack([v.detach().reshape(()).to(wide_float(v.device)) for v in terms.values()]).tolist()
    return dict(zip(terms, values, strict=True))

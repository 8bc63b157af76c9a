"""Train a pose machine on a crop training set and export it to ONNX (``train`` extra).

Batches are drawn with a generator seeded by (seed, step), so a run resumed from its
checkpoint sees the same batches as one that never stopped. Augmentation per crop: a
horizontal flip that also exchanges left and right labels (the mirrored animal's left
limb is the original's right), rotation and scale, grey conversion (as a Mono8 camera
gives), colour gain, contrast, brightness, sensor noise and blur. Targets are Gaussian
belief maps (``sigma_cells`` map cells) at visible landmarks, background = 1 - their
maximum; every stage is supervised with the mean squared error.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from inference.geometry.atomic_write import atomic_write
from inference.geometry.skeleton import MACAQUE
from inference.model.export import MEAN, STD, export_onnx, torch_vs_onnxruntime
from inference.model.networks import STRIDE, PoseMachine, PoseMachineConfig, demo_config
from inference.model.training_set import CropBatch, load_training_set

CHECKPOINT_FORMAT = "oms-pose-checkpoint/1"
_SWAP = MACAQUE.swap_permutation
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


class TrainingInputError(ValueError):
    """A training set, checkpoint or recipe that does not fit the run asked for (the
    operator's to fix: the CLI prints it as such)."""


RUN_ONLY_SETTINGS = ("checkpoint_every", "threads")  # settings a resumed run may change


@dataclass(frozen=True)
class TrainingRecipe:
    steps: int = 3000
    batch_size: int = 32
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    sigma_cells: float = 1.0
    crop_scale: float = 1.3
    seed: int = 0
    checkpoint_every: int = 100
    threads: int = 1

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "checkpoint_every", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class TrainingReport:
    model_path: Path
    steps: int
    final_loss: float
    wall_s: float
    torch_vs_ort_max_abs: float
    record: dict


def augment(
    batch: CropBatch, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(images (n, S, S, 3) float32 0..255, points (n, 13, 2), visible (n, 13)) augmented."""
    n, size = len(batch.images), batch.images.shape[1]
    images = np.empty(batch.images.shape, dtype=np.float32)
    points = np.empty(batch.points.shape, dtype=np.float64)
    visible = batch.visible.copy()
    centre = (size - 1) / 2.0
    for i in range(n):
        angle = rng.uniform(-25, 25) if rng.random() < 0.5 else 0.0
        matrix = np.vstack(
            [cv2.getRotationMatrix2D((centre, centre), angle, rng.uniform(0.85, 1.15)), [0, 0, 1]]
        )
        flip = rng.random() < 0.5
        if flip:
            matrix = np.array([[-1.0, 0, size - 1], [0, 1, 0], [0, 0, 1]]) @ matrix
        image = cv2.warpAffine(batch.images[i], matrix[:2], (size, size), flags=cv2.INTER_LINEAR)
        if rng.random() < 0.3:
            image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.5, 1.5))
        images[i] = image
        p = batch.points[i].astype(np.float64) @ matrix[:2, :2].T + matrix[:2, 2]
        v = batch.visible[i]
        if flip:
            p, v = p[_SWAP], v[_SWAP]
        points[i] = p
        visible[i] = v & np.all((p >= -0.5) & (p < size - 0.5), axis=-1)
    grey = rng.random(n) < 0.5
    images[grey] = (images[grey] @ _LUMA)[..., None]
    gain = rng.uniform(0.6, 1.4, (n, 1, 1, 1)) * rng.uniform(0.9, 1.1, (n, 1, 1, 3))
    gain[grey] = gain[grey][..., :1]
    mid = 128.0
    images = (images - mid) * rng.uniform(0.7, 1.3, (n, 1, 1, 1)) + mid
    images = images * gain + rng.uniform(-25, 25, (n, 1, 1, 1))
    images += rng.normal(0.0, 1.0, images.shape).astype(np.float32) * rng.uniform(
        0, 6, (n, 1, 1, 1)
    )
    return np.clip(images, 0, 255).astype(np.float32), points, visible


def target_maps(
    points: np.ndarray, visible: np.ndarray, size: int, sigma_cells: float
) -> np.ndarray:
    """(n, 14, S/8, S/8) float32 Gaussian beliefs at visible landmarks, then background."""
    cells = size // STRIDE
    q = (points + 0.5) / STRIDE - 0.5  # map-cell coordinates
    grid = np.arange(cells, dtype=np.float64)
    gx = np.exp(-((grid[None, None, :] - q[..., 0:1]) ** 2) / (2 * sigma_cells**2))
    gy = np.exp(-((grid[None, None, :] - q[..., 1:2]) ** 2) / (2 * sigma_cells**2))
    maps = gy[..., :, None] * gx[..., None, :] * visible[..., None, None]
    background = 1.0 - maps.max(axis=1, keepdims=True)
    return np.concatenate([maps, background], axis=1).astype(np.float32)


def to_input(images: np.ndarray) -> np.ndarray:
    """(n, S, S, 3) float 0..255 RGB -> (n, 3, S, S) float32 normalised as exported."""
    x = (images / 255.0 - np.asarray(MEAN, np.float32)) / np.asarray(STD, np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2), dtype=np.float32)


def learning_rate(recipe: TrainingRecipe, step: int) -> float:
    """Linear warm-up, then cosine decay to 1 % of the peak."""
    if step < recipe.warmup_steps:
        return recipe.learning_rate * (step + 1) / recipe.warmup_steps
    t = (step - recipe.warmup_steps) / max(1, recipe.steps - recipe.warmup_steps)
    return recipe.learning_rate * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * min(t, 1.0))))


def _data_fingerprint(manifest: dict, data: CropBatch) -> dict:
    return {
        "crops": len(data.images),
        "crop_size": manifest["crop_size"],
        "shards": len(manifest["shards"]),
    }


def train(
    data_dir: Path,
    out: Path,
    recipe: TrainingRecipe,
    *,
    config: PoseMachineConfig | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> TrainingReport | None:
    """Train on ``data_dir`` and write the ONNX model ``out`` plus ``out``.training.json.

    The checkpoint (default ``out`` + ``.ckpt``) is written every ``checkpoint_every``
    steps and when interrupted (Ctrl-C); with ``resume`` training continues from it,
    which must come from the same recipe, model and data. ``stop_after`` ends this run
    after that many steps with the checkpoint written and returns None (a run in parts).
    """
    out = Path(out)
    checkpoint = Path(checkpoint) if checkpoint else out.with_name(out.name + ".ckpt")
    torch.set_num_threads(recipe.threads)
    manifest, data = load_training_set(Path(data_dir))
    size = manifest["crop_size"]
    config = config or demo_config()
    if config.input_size != size:
        config = dataclasses.replace(config, input_size=size)
    if len(data.images) < recipe.batch_size:
        raise TrainingInputError(
            f"{data_dir}: {len(data.images)} crops, fewer than one batch of {recipe.batch_size}"
        )
    fingerprint = _data_fingerprint(manifest, data)
    torch.manual_seed(recipe.seed)
    net = PoseMachine(config)
    optimiser = torch.optim.AdamW(
        net.parameters(), lr=recipe.learning_rate, weight_decay=recipe.weight_decay
    )
    start, elapsed_s, losses = 0, 0.0, []
    extended: list[dict] = []  # earlier runs this one extends (from_steps, at_step, to_steps)
    if resume:
        if not checkpoint.is_file():
            raise TrainingInputError(f"--resume: no checkpoint at {checkpoint}")
        state = torch.load(checkpoint, weights_only=False)
        saved_recipe = dict(state.get("recipe") or {})
        # How often a run saves and on how many threads it runs do not change what it
        # trains: a resumed run may change them (a checkpoint saved every 1,500 steps
        # extended with the CLI's every 100).
        for key in RUN_ONLY_SETTINGS:
            if key in saved_recipe:
                saved_recipe[key] = getattr(recipe, key)
        state["recipe"] = saved_recipe
        extended = list(state.get("extended", []))
        if saved_recipe.get("steps") != recipe.steps and "steps" in saved_recipe:
            # Extending a run: every other setting must match, and the new total must
            # lie past the checkpoint. The schedule becomes that of the new total, a warm
            # restart of the cosine (recorded in the training record).
            if recipe.steps <= state["step"]:
                raise TrainingInputError(
                    f"--steps {recipe.steps}: the checkpoint {checkpoint} is already at step "
                    f"{state['step']}; to extend its run pass more steps than that"
                )
            extended = [*extended, {"from_steps": saved_recipe["steps"], "at_step": state["step"],
                                    "to_steps": recipe.steps}]
            saved_recipe["steps"] = recipe.steps
            state["recipe"] = saved_recipe
        for key, now in (
            ("format", CHECKPOINT_FORMAT),
            ("recipe", dataclasses.asdict(recipe)),
            ("config", dataclasses.asdict(config)),
            ("data", fingerprint),
        ):
            if _jsonable(state.get(key)) != _jsonable(now):
                raise TrainingInputError(
                    f"{checkpoint}: its {key} is {state.get(key)!r}, this run's is {now!r}; "
                    "resume with the same settings or start afresh without --resume"
                )
        net.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimizer"])
        start, elapsed_s, losses = state["step"], state["elapsed_s"], state["losses"]
    elif checkpoint.exists():
        raise TrainingInputError(
            f"a checkpoint {checkpoint} exists: pass --resume to continue it, or delete it"
        )

    def save(step: int) -> None:
        state = {
            "format": CHECKPOINT_FORMAT,
            "recipe": dataclasses.asdict(recipe),
            "config": dataclasses.asdict(config),
            "data": fingerprint,
            "model": net.state_dict(),
            "optimizer": optimiser.state_dict(),
            "step": step,
            "elapsed_s": elapsed_s,
            "losses": losses,
            "extended": extended,
        }
        with atomic_write(checkpoint, durable=False) as handle:
            torch.save(state, handle)

    net.train()
    bar = tqdm(
        total=recipe.steps,
        initial=start,
        desc="train",
        unit="step",
        disable=not progress,
        dynamic_ncols=True,
    )
    t_last = time.perf_counter()
    window: list[float] = []
    step_times: list[float] = []
    end = recipe.steps if stop_after is None else min(recipe.steps, start + stop_after)
    done = start
    with bar:
        try:
            for step in range(start, end):
                rng = np.random.default_rng([recipe.seed, step])
                pick = rng.choice(len(data.images), recipe.batch_size, replace=False)
                images, points, visible = augment(
                    CropBatch(data.images[pick], data.points[pick], data.visible[pick]), rng
                )
                x = torch.from_numpy(to_input(images))
                y = torch.from_numpy(target_maps(points, visible, size, recipe.sigma_cells))
                for group in optimiser.param_groups:
                    group["lr"] = learning_rate(recipe, step)
                beliefs = net(x)
                loss = sum(torch.mean((b - y) ** 2) for b in beliefs)
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
                done = step + 1
                now = time.perf_counter()
                elapsed_s += now - t_last
                step_times = [*step_times[-49:], now - t_last]
                t_last = now
                window = [*window[-49:], loss.item()]
                losses.append(window[-1])
                bar.update(1)
                bar.set_postfix(
                    loss=f"{np.mean(window):.5f}",
                    crops_per_s=f"{recipe.batch_size * len(step_times) / sum(step_times):.1f}",
                )
                if done % recipe.checkpoint_every == 0:
                    save(done)
        except KeyboardInterrupt:
            save(done)  # Ctrl-C keeps the work: --resume continues from here
            raise
    save(done)
    if done < recipe.steps:
        return None
    return _finish(net, out, recipe, manifest, data, losses, elapsed_s, extended)


def export_checkpoint(data_dir: Path, out: Path, checkpoint: Path | None = None) -> TrainingReport:
    """Write ``out`` from a checkpoint as it stands, without training further (a run
    cut short); its training record says at which step of how many it stopped."""
    out = Path(out)
    checkpoint = Path(checkpoint) if checkpoint else out.with_name(out.name + ".ckpt")
    if not checkpoint.is_file():
        raise TrainingInputError(f"no checkpoint at {checkpoint}")
    state = torch.load(checkpoint, weights_only=False)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise TrainingInputError(
            f"{checkpoint}: format must be {CHECKPOINT_FORMAT!r}, got {state.get('format')!r}"
        )
    fields = dict(state["config"])
    fields["backbone"] = tuple(tuple(layer) for layer in fields["backbone"])
    net = PoseMachine(PoseMachineConfig(**fields))
    net.load_state_dict(state["model"])
    recipe = TrainingRecipe(**state["recipe"])
    manifest, data = load_training_set(Path(data_dir))
    return _finish(net, out, recipe, manifest, data, state["losses"], state["elapsed_s"],
                   state.get("extended", []))


def _jsonable(value):
    return json.loads(json.dumps(value, default=str))


def machine_description() -> str:
    """CPU model, cores and OS of this machine, for the training record."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}"


def _finish(
    net: PoseMachine,
    out: Path,
    recipe: TrainingRecipe,
    manifest: dict,
    data: CropBatch,
    losses: list[float],
    elapsed_s: float,
    extended: list[dict] | tuple = (),
) -> TrainingReport:
    """Export, check torch against ONNX Runtime, and write the training record."""
    record = {
        "model": net.config.name,
        "config": _jsonable(dataclasses.asdict(net.config)),
        "recipe": dataclasses.asdict(recipe),
        "data": {
            "crops": len(data.images),
            "crop_size": manifest["crop_size"],
            "source": manifest["source"],
        },
        "steps": len(losses),
        "steps_planned": recipe.steps,
        "extended": list(extended),  # each a warm restart of the schedule at at_step
        "final_loss_mean_last_100": float(np.mean(losses[-100:])),
        "training_wall_s": round(elapsed_s, 1),
        "machine": machine_description(),
        "threads": recipe.threads,
        "torch": torch.__version__,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    export_onnx(
        net,
        out,
        crop_scale=recipe.crop_scale,
        extra_metadata={"training_seed": str(recipe.seed), "training_steps": str(len(losses))},
    )
    rng = np.random.default_rng(recipe.seed)
    pick = rng.choice(len(data.images), min(8, len(data.images)), replace=False)
    diff = torch_vs_onnxruntime(net, out, to_input(data.images[pick].astype(np.float32)))
    record["torch_vs_onnxruntime_max_abs"] = diff
    out.with_name(out.name + ".training.json").write_text(json.dumps(record, indent=2) + "\n")
    return TrainingReport(
        out, len(losses), record["final_loss_mean_last_100"], elapsed_s, diff, record
    )

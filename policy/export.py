"""The exported-policy format: `<stem>.pt` (TorchScript), `<stem>.onnx` and the sidecar `<stem>.json`,
and `export_checkpoint`, which writes it from a training checkpoint (`cfswarm export`).

The sidecar carries the environment the actor was trained under (from which its observation spec
and action scale, MPE force u = scale * a, are derived), the network, the trainer's settings with
their hash, and the sha256 of both model files so that a swapped or truncated file is refused at
load time (policy/runtime.py). A residual actor's sidecar also names its base controller, what the residual
acts on and its range (`base`, docs/policy.md §5): the model's output alone is not the policy.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from cfswarm.policy.baselines import GOAL_FEATURES
from cfswarm.policy.checkpoint import BEST_NAME, CHECKPOINT_NAME, load_checkpoint
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.networks import Actor, NetworkConfig
from cfswarm.policy.observation import ObservationSpec
from cfswarm.policy.residual import ResidualSpec

FORMAT_NAME = "cfswarm-policy"
# 2: the sidecar carries the whole training environment (docs/policy.md §2); 3: and a residual actor's base
# controller (§5), which a version-2 reader would ignore, flying the residual alone; 4: and what the residual acts
# on (`base.acts_on`, §5.2), which a version-3 reader would ignore, adding a goal offset to the force; 5: an actor
# may read its base's plan, a third model input (`network.goal_input`, §5.3), which a version-4 reader would not feed
FORMAT_VERSION = 5
READABLE_VERSIONS = (2, 3, 4, 5)
INPUT_NAMES = ("image", "velocity")  # every actor's inputs, in the model's order
GOAL_INPUT_NAME = "goal"  # and a goal-seeing residual actor's third: its base's plan (GoalPlan.features)
OUTPUT_NAME = "action"
ONNX_OPSET = 17


def input_names(goal_input: bool) -> tuple[str, ...]:
    """The model's input names, in its order: the one list the exporter, the ONNX check and the runtime use."""
    return INPUT_NAMES + ((GOAL_INPUT_NAME,) if goal_input else ())


def canonical_hash(data: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def sidecar_path(path: str | Path) -> Path:
    """The JSON sidecar for a policy stem or any of its three files."""
    path = Path(path)
    return path.with_suffix(".json") if path.suffix in (".pt", ".onnx", ".json") else Path(f"{path}.json")


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class PolicyMetadata:
    """What an exported actor needs to be run correctly; written as the JSON sidecar.

    `environment` is everything the actor was trained under (physics and time step, GP model and
    consensus, communication range, observation, reward): the one source that training and the ground
    station both build from (docs/policy.md §2). The sidecar's `observation` and `action` sections are
    derived from it, for readers that only need the contract."""

    environment: EnvConfig
    network: dict[str, Any] = field(default_factory=dict)  # NetworkConfig.to_dict() of the actor
    training: dict[str, Any] = field(default_factory=dict)  # the trainer's settings, steps and updates
    base: ResidualSpec | None = None  # a residual actor's base controller and range; None: the actor is the policy
    format_version: int = FORMAT_VERSION

    @property
    def observation(self) -> ObservationSpec:
        return self.environment.observation_spec

    @property
    def training_hash(self) -> str:
        return canonical_hash(self.training)

    @property
    def goal_input(self) -> bool:
        return bool(self.network.get("goal_input", False))

    def to_dict(self, files: dict[str, dict[str, str]]) -> dict[str, Any]:
        h = self.observation.half_size
        physics = self.environment.physics
        base = {} if self.base is None else {"base": self.base.to_dict()}
        return base | {
            "format": FORMAT_NAME,
            "format_version": self.format_version,
            "environment": self.environment.to_dict(),
            "environment_hash": self.environment.digest(),
            "observation": self.observation.to_dict(),
            "inputs": {
                "image": ["agents", 3, self.observation.image_size, self.observation.image_size],
                "velocity": ["agents", self.observation.velocity_dim],
            }
            | ({GOAL_INPUT_NAME: ["agents", GOAL_FEATURES]} if self.goal_input else {}),
            "workspace": {"frame": "policy", "low": [-h, -h], "high": [h, h]},
            "action": {
                "dim": 2,
                "range": [-1.0, 1.0],
                "scale": physics.accel,
                "meaning": "MPE force u = scale * a",
                "max_speed": physics.max_speed,
            },
            "network": self.network,
            "training": self.training,
            "training_hash": self.training_hash,
            "files": files,
        }


@dataclass(frozen=True)
class ExportedFiles:
    torchscript: Path
    onnx: Path
    metadata: Path


def export_actor(actor: Actor, path: str | Path, metadata: PolicyMetadata) -> ExportedFiles:
    """Write `<path>.pt`, `<path>.onnx` and `<path>.json` (path is the stem; a suffix is dropped)."""
    stem = Path(path)
    stem = stem.with_suffix("") if stem.suffix in (".pt", ".onnx", ".json") else stem
    stem.parent.mkdir(parents=True, exist_ok=True)
    spec = metadata.observation
    if actor.config.image_size != spec.image_size or actor.config.in_channels != len(spec.channels):
        raise ValueError(
            f"actor was built for {actor.config.in_channels} channels at {actor.config.image_size}px but the "
            f"metadata describes {len(spec.channels)} channels at {spec.image_size}px"
        )
    if metadata.goal_input != actor.config.goal_input or (metadata.goal_input and metadata.base is None):
        raise ValueError(
            f"the actor {'reads' if actor.config.goal_input else 'does not read'} a goal input but the metadata's "
            "network says otherwise, or names no base controller to plan it: pass network=actor.config.to_dict() "
            "and the residual's base"
        )
    example: tuple[torch.Tensor, ...] = (
        torch.zeros(2, len(spec.channels), spec.image_size, spec.image_size),
        torch.zeros(2, spec.velocity_dim),
    ) + ((torch.zeros(2, GOAL_FEATURES),) if actor.config.goal_input else ())
    names = input_names(actor.config.goal_input)
    was_training = actor.training
    actor.eval()
    try:
        # torch >= 2.10 deprecates TorchScript and the TorchScript-based ONNX exporter (the dynamo
        # one needs onnxscript); both still work and TorchScript is this format's portable file
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.trace(actor, example)
            torchscript = Path(f"{stem}.pt")
            traced.save(str(torchscript))
            onnx_path = Path(f"{stem}.onnx")
            torch.onnx.export(
                actor,
                example,
                str(onnx_path),
                input_names=list(names),
                output_names=[OUTPUT_NAME],
                dynamic_axes={name: {0: "agents"} for name in (*names, OUTPUT_NAME)},
                opset_version=ONNX_OPSET,
                dynamo=False,
            )
    finally:
        actor.train(was_training)
    files = {
        "torchscript": {"name": torchscript.name, "sha256": file_sha256(torchscript)},
        "onnx": {"name": onnx_path.name, "sha256": file_sha256(onnx_path)},
    }
    sidecar = Path(f"{stem}.json")
    sidecar.write_text(json.dumps(metadata.to_dict(files), indent=2, sort_keys=True) + "\n")
    return ExportedFiles(torchscript, onnx_path, sidecar)


def export_checkpoint(checkpoint: Path, out: Path) -> ExportedFiles:
    """Export the actor of a training checkpoint (checkpoint.pt or best.pt) with the environment and
    network it was trained with, read from the checkpoint itself (never the trainer's code)."""
    if not checkpoint.is_file():
        raise ValueError(f"{checkpoint}: no such file; export reads a training run's {CHECKPOINT_NAME} or {BEST_NAME}")
    if sidecar_path(checkpoint).is_file() and checkpoint.suffix in (".pt", ".onnx", ".json"):
        raise ValueError(
            f"{checkpoint} is already an exported policy (its sidecar {sidecar_path(checkpoint).name} is "
            f"beside it): fly or evaluate it as it is (--policy {sidecar_path(checkpoint)}); export reads "
            f"a training run's {CHECKPOINT_NAME} or {BEST_NAME}"
        )
    saved = load_checkpoint(checkpoint, torch.device("cpu"))
    try:
        env_config = EnvConfig.from_dict(saved["environment"])
        network = NetworkConfig(**saved["network"])
        actor = Actor(network)
        actor.load_state_dict(saved["networks"]["actor"])
        steps, updates = int(saved["run"]["step"]), int(saved["run"]["updates"])
        base = ResidualSpec.of_training(saved["config"])
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise ValueError(
            f"{checkpoint}: a format-2 checkpoint without a usable actor, environment or network "
            f"({error.__class__.__name__}: {error}); export another checkpoint"
        ) from None
    metadata = PolicyMetadata(
        env_config,
        network=network.to_dict(),
        training={"trainer": saved["config"], "steps": steps, "updates": updates},
        base=base,
    )
    return export_actor(actor, out, metadata)

"""Load an exported policy, check it fits the running configuration, and act batched over agents.

Every way a file can be wrong is refused with a `PolicyFileError` (not a policy, unreadable,
wrong format version, model file missing or altered) or a `PolicyMismatchError` (a good policy
built for another observation: channels, image size, workspace, encoding, action scale), and the
message says what was expected and how to fix it. A residual actor (its sidecar names a `base`
controller, docs/policy.md §5) acts as that controller with the model's output added to its force or its goal
(policy/residual.py).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
from cfswarm.policy.baselines import GOAL_FEATURES, GoalPlan
from cfswarm.policy.export import (
    FORMAT_NAME,
    OUTPUT_NAME,
    READABLE_VERSIONS,
    file_sha256,
    input_names,
    sidecar_path,
)
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.observation import Observation, ObservationSpec
from cfswarm.policy.residual import ResidualActions, ResidualSpec

ActorFunction = Callable[..., np.ndarray]  # (image, velocity[, goal]) batches, in input_names' order -> actions

BACKENDS = ("torchscript", "onnx")
ACTION_DIM = 2
_REQUIRED_KEYS = ("format", "format_version", "environment", "observation", "action", "files", "training_hash")


class PolicyFileError(ValueError):
    """The file is not a usable cfswarm policy."""


class PolicyMismatchError(ValueError):
    """The policy is valid but was exported for a different observation or action contract."""


def read_metadata(path: str | Path) -> dict[str, Any]:
    sidecar = sidecar_path(path)
    if not sidecar.is_file():
        raise PolicyFileError(
            f"{path}: no policy metadata {sidecar.name} beside it; an exported policy is three files "
            f"(<stem>.pt, <stem>.onnx, <stem>.json) written by cfswarm.policy.export.export_actor"
        )
    try:
        data = json.loads(sidecar.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise PolicyFileError(f"{sidecar}: not a cfswarm policy sidecar (not JSON: {error})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise PolicyFileError(f"{sidecar}: not a cfswarm policy (its 'format' is not {FORMAT_NAME!r})")
    if data.get("format_version") not in READABLE_VERSIONS:
        raise PolicyFileError(
            f"{sidecar}: policy format version {data.get('format_version')!r}, this cfswarm reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}; re-export the actor with this cfswarm's export_actor"
        )
    missing = [key for key in _REQUIRED_KEYS if key not in data]
    if missing:
        raise PolicyFileError(f"{sidecar}: policy metadata lacks {', '.join(missing)}; re-export the actor")
    for key in ("environment", "observation", "action", "files", "base", "network"):
        if key in data and not isinstance(data[key], dict):
            raise PolicyFileError(f"{sidecar}: '{key}' is {type(data[key]).__name__}, not a table; re-export the actor")
    return data


def spec_mismatches(policy: ObservationSpec, running: ObservationSpec) -> list[str]:
    """One readable line per field on which the policy and the running configuration disagree."""
    return [
        f"{f.name}: the policy expects {getattr(policy, f.name)!r}, the running configuration has "
        f"{getattr(running, f.name)!r}"
        for f in fields(ObservationSpec)
        if getattr(policy, f.name) != getattr(running, f.name)
    ]


class ExportedPolicy:
    """An exported actor behind the Policy interface, on TorchScript (default) or onnxruntime. A residual
    actor's base controller is tuned to `sensor_sigma_n` (default: the sigma_n it was trained with).
    `row_by_row`: one forward pass per agent, as a distributed flight runs it, so that each agent's action has the
    bits an agent computes for its own row alone (TorchScript rounds a batch of one differently from a larger
    batch: docs/distribution.md §8); training, evaluation and in-process flights run the batch."""

    def __init__(
        self,
        path: Path,
        metadata: dict[str, Any],
        backend: str,
        sensor_sigma_n: float | None = None,
        row_by_row: bool = False,
    ):
        self.path = path
        self.metadata = metadata
        self.backend = backend
        self.row_by_row = row_by_row
        self.name = f"{path.stem} ({backend})"
        try:
            self.spec = ObservationSpec.from_dict(metadata["observation"])
        except (TypeError, KeyError, ValueError) as error:
            raise PolicyFileError(f"{path}: observation spec in the metadata is unreadable ({error})") from None
        try:
            self.environment = EnvConfig.from_dict(metadata["environment"])
        except (TypeError, KeyError, ValueError) as error:
            raise PolicyFileError(f"{path}.json: 'environment' is unreadable ({error}); re-export the actor") from None
        self.action_scale = self._positive_number("scale", "the MPE force scale u = scale * a it was trained with")
        self.max_speed = self._positive_number("max_speed", "the MPE speed limit it was trained with")
        derived = {
            "observation": (self.spec, self.environment.observation_spec),
            "action.scale": (self.action_scale, self.environment.physics.accel),
            "action.max_speed": (self.max_speed, self.environment.physics.max_speed),
        }
        for key, (written, trained) in derived.items():
            if written != trained:
                raise PolicyFileError(
                    f"{path}.json: {key} is {written!r} but the environment it was trained under gives {trained!r}; "
                    "the sidecar was edited: restore the one written by export, or re-export the actor"
                )
        self.residual = self._residual(sensor_sigma_n)
        self.goal_input = self._goal_input()
        if self.residual is not None:
            spec = self.residual.spec
            self.name = (
                f"{path.stem} ({backend}, residual on {spec.controller}{' goal' if spec.acts_on == 'goal' else ''})"
            )
        if metadata["action"].get("dim") != ACTION_DIM:
            raise PolicyFileError(
                f"{self.path}.json: action.dim is {metadata['action'].get('dim')!r}; a cfswarm policy outputs "
                f"{ACTION_DIM} numbers per agent (a planar force): re-export the actor with export_actor"
            )
        self._run = self._load_model(Path(f"{path}.{'onnx' if backend == 'onnx' else 'pt'}"))
        self._warm_up()

    def _residual(self, sensor_sigma_n: float | None) -> ResidualActions | None:
        """The base controller a residual actor's output is added to; None for a plain actor."""
        if "base" not in self.metadata:
            return None
        try:
            spec = ResidualSpec.from_dict(self.metadata["base"])
        except ValueError as error:
            raise PolicyFileError(
                f"{self.path}.json: 'base' is unusable ({error}); restore the sidecar written by export, or re-export"
            ) from None
        sigma_n = self.environment.gp.sigma_n if sensor_sigma_n is None else sensor_sigma_n
        return ResidualActions(spec, sigma_n, self.environment.physics)

    def _goal_input(self) -> bool:
        """Whether the model reads its base's plan as a third input (format 5, docs/policy.md §5.3)."""
        value = self.metadata.get("network", {}).get("goal_input", False)
        if not isinstance(value, bool) or (value and self.residual is None):
            raise PolicyFileError(
                f"{self.path}.json: network.goal_input is {value!r}; it is true or false, and true only for a "
                "residual actor (its 'base' plans the goal): restore the sidecar written by export, or re-export"
            )
        return value

    def _positive_number(self, key: str, meaning: str) -> float:
        """metadata["action"][key] as a finite positive float, or a PolicyFileError naming file and key."""
        action = self.metadata["action"]
        value = action.get(key) if isinstance(action, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
            raise PolicyFileError(
                f"{self.path}.json: action.{key} is {value!r}, it must be a positive number ({meaning}); "
                "restore the sidecar written by export, or re-export the actor"
            )
        return float(value)

    def _warm_up(self) -> None:
        """Two calls at load time: TorchScript's profiling executor optimises the module over its first
        two runs (about 130 ms measured), which would otherwise land on a flight's first policy steps.
        They run three agents, so that a model whose output is not (agents, 2) is refused here rather
        than failing every step of a flight."""
        size, agents = self.spec.image_size, 3
        image = np.zeros((agents, len(self.spec.channels), size, size), dtype=np.float32)
        inputs = [image, np.zeros((agents, self.spec.velocity_dim), dtype=np.float32)]
        inputs += [np.zeros((agents, GOAL_FEATURES), dtype=np.float32)] if self.goal_input else []
        try:
            outputs = [np.asarray(self._run(*inputs)) for _ in range(2)]
        except Exception as error:  # noqa: BLE001 - torch and onnxruntime raise their own types
            raise PolicyFileError(
                f"{self.path}: the model does not accept the inputs its metadata describes "
                f"({error.__class__.__name__}); re-export it"
            ) from None
        if outputs[-1].shape != (agents, ACTION_DIM):
            raise PolicyFileError(
                f"{self.path}: the model maps {agents} agents' inputs to an output of shape {outputs[-1].shape}, "
                f"the metadata (action.dim) says ({agents}, {ACTION_DIM}); this model is not the actor the sidecar "
                "describes: re-export the actor with export_actor"
            )

    def _load_model(self, model_path: Path) -> ActorFunction:
        entry = self.metadata["files"].get(self.backend)
        if not model_path.is_file() or not isinstance(entry, dict):
            raise PolicyFileError(f"{model_path}: the {self.backend} file of this policy is missing; re-export it")
        if file_sha256(model_path) != entry.get("sha256"):
            raise PolicyFileError(
                f"{model_path}: its sha256 differs from the one recorded in {self.path.name}.json "
                f"(altered, truncated or from another export); use the three files of one export together"
            )
        if self.backend == "onnx":
            return self._load_onnx(model_path, input_names(self.goal_input))
        return self._load_torchscript(model_path)

    @staticmethod
    def _load_torchscript(model_path: Path) -> ActorFunction:
        import warnings

        import torch

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # torch >= 2.10 deprecates TorchScript
                module = torch.jit.load(str(model_path), map_location="cpu").eval()
        except Exception as error:  # noqa: BLE001 - torch raises RuntimeError, ValueError, ... by damage
            raise PolicyFileError(f"{model_path}: not a TorchScript module ({error.__class__.__name__})") from None

        def run(*inputs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                result: np.ndarray = module(*(torch.from_numpy(array) for array in inputs)).numpy()
                return result

        return run

    @staticmethod
    def _load_onnx(model_path: Path, expected: tuple[str, ...]) -> ActorFunction:
        try:
            import onnxruntime
        except ImportError:
            raise PolicyFileError("the onnx backend needs onnxruntime: pip install 'cfswarm[onnx]'") from None
        try:
            session = onnxruntime.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
        except Exception as error:  # noqa: BLE001 - onnxruntime raises its own exception types
            raise PolicyFileError(f"{model_path}: not an ONNX model ({error.__class__.__name__})") from None
        names = tuple(i.name for i in session.get_inputs())
        if names != expected:
            raise PolicyFileError(f"{model_path}: ONNX inputs are {names}, this policy's sidecar describes {expected}")

        def run(*inputs: np.ndarray) -> np.ndarray:
            result: np.ndarray = session.run([OUTPUT_NAME], dict(zip(expected, inputs, strict=True)))[0]
            return result

        return run

    def check_compatible(self, running: ObservationSpec, action_scale: float | None = None) -> None:
        problems = spec_mismatches(self.spec, running)
        if action_scale is not None and not np.isclose(action_scale, self.action_scale):
            problems.append(
                f"action scale: the policy was trained with {self.action_scale}, running with {action_scale}"
            )
        if problems:
            raise PolicyMismatchError(
                f"{self.path.name} does not fit the running configuration:\n  - "
                + "\n  - ".join(problems)
                + "\nuse a policy exported for this configuration, or change the configuration to match it"
            )

    def reset(self, seed: int | None = None) -> None:
        """The actor is deterministic and stateless."""

    def act(self, observation: Observation) -> np.ndarray:
        """(..., N, 3, H, W) images and (..., N, 2) velocities -> (..., N, 2) actions in [-1, 1]. A residual actor's
        base plans once; a goal-seeing model reads that plan, and the base flies it with the model's output."""
        if self.residual is None:
            return self.model_output(observation)
        plan = self.residual.plan(observation)
        return self.residual(observation, self.model_output(observation, plan), plan)

    def model_output(self, observation: Observation, plan: GoalPlan | None = None) -> np.ndarray:
        """The model's own output (..., N, 2) in [-1, 1]: the action, or a residual actor's residual. A goal-seeing
        model reads `plan` (its base's plan of this observation; planned here when not given)."""
        self.check_compatible(observation.spec)
        images = np.asarray(observation.images, dtype=np.float32)
        size = self.spec.image_size
        if images.shape[-3:] != (len(self.spec.channels), size, size):
            raise PolicyMismatchError(
                f"observation images are {images.shape[-3:]}, the policy needs {(len(self.spec.channels), size, size)}"
            )
        lead = images.shape[:-3]
        flat_images = np.ascontiguousarray(images.reshape((-1,) + images.shape[-3:]))
        velocities = np.ascontiguousarray(np.asarray(observation.velocities, dtype=np.float32).reshape(-1, 2))
        inputs = [flat_images, velocities]
        if self.goal_input:
            assert self.residual is not None  # _goal_input refuses a goal input without a base
            plan = self.residual.plan(observation) if plan is None else plan
            inputs.append(np.ascontiguousarray(plan.features().reshape(-1, GOAL_FEATURES)))
        if self.row_by_row:
            actions = np.concatenate([self._run(*(x[k : k + 1] for x in inputs)) for k in range(len(velocities))])
        else:
            actions = self._run(*inputs)
        result: np.ndarray = np.clip(actions.astype(np.float64), -1.0, 1.0).reshape(lead + (2,))
        return result


def load_policy(
    path: str | Path,
    expected: ObservationSpec | None = None,
    action_scale: float | None = None,
    backend: str = "torchscript",
    sensor_sigma_n: float | None = None,
    row_by_row: bool = False,
) -> ExportedPolicy:
    """Load an exported policy (its stem or any of its three files) and, when the running
    configuration is given, refuse it unless it fits (PolicyFileError, PolicyMismatchError).
    `sensor_sigma_n`: the running sensor's noise, to which a residual actor's base controller is tuned."""
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} is not one of {BACKENDS}")
    path = Path(path)
    metadata = read_metadata(path)
    stem = sidecar_path(path).with_suffix("")
    policy = ExportedPolicy(stem, metadata, backend, sensor_sigma_n, row_by_row)
    if expected is not None or action_scale is not None:
        policy.check_compatible(expected or policy.spec, action_scale)
    return policy

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from cfswarm.policy.env import BatchedTargetSearchEnv, EnvConfig
from cfswarm.policy.export import PolicyMetadata, export_actor
from cfswarm.policy.networks import Actor, NetworkConfig
from cfswarm.policy.observation import GROUND_TRUTH_CHANNELS, ObservationSpec
from cfswarm.policy.runtime import PolicyFileError, PolicyMismatchError, load_policy

SIZE = 32


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(0)
    actor = Actor(NetworkConfig(image_size=SIZE))
    with torch.no_grad():  # a non-trivial last layer so that the outputs are not all ~0
        actor.mlp[-1].weight.normal_(0.0, 0.5)
    config = EnvConfig(image_size=SIZE)
    metadata = PolicyMetadata(config, network=actor.config.to_dict(), training={"steps": 0})
    files = export_actor(actor, tmp_path_factory.mktemp("policy") / "actor", metadata)
    return actor.eval(), files, config


def observation(config, batch=2, seed=1):
    env = BatchedTargetSearchEnv(config, batch, seed)
    env.reset()
    return env.step(np.random.default_rng(seed).uniform(-1, 1, (batch, config.scenario.n_agents, 2))).observation


def test_torchscript_and_onnx_equal_eager_torch(exported):
    actor, files, config = exported
    obs = observation(config)
    with torch.no_grad():
        eager = (
            actor(
                torch.from_numpy(obs.images.reshape(-1, 3, SIZE, SIZE)),
                torch.from_numpy(obs.velocities.reshape(-1, 2).astype(np.float32)),
            )
            .numpy()
            .reshape(2, 3, 2)
        )
    assert np.abs(eager).max() > 0.05
    for backend in ("torchscript", "onnx"):
        policy = load_policy(files.metadata, expected=config.observation_spec, action_scale=0.5, backend=backend)
        actions = policy.act(obs)
        assert actions.shape == (2, 3, 2)
        np.testing.assert_allclose(actions, eager, atol=1e-5)


def test_metadata_sidecar_describes_the_contract(exported):
    _, files, _ = exported
    data = json.loads(files.metadata.read_text())
    assert data["format"] == "cfswarm-policy" and data["format_version"] == 5 and "base" not in data
    assert data["observation"]["image_size"] == SIZE and data["observation"]["channels"][2] == "agent_centric"
    assert data["action"]["scale"] == 0.5 and data["workspace"]["low"] == [-1.0, -1.0]
    assert len(data["training_hash"]) == 64


def test_any_of_the_three_files_or_the_stem_loads(exported):
    _, files, _ = exported
    for path in (files.torchscript, files.onnx, files.metadata, files.metadata.with_suffix("")):
        assert load_policy(path).spec.image_size == SIZE


@pytest.mark.parametrize(
    "running, message",
    [
        (ObservationSpec(image_size=64), "image_size"),
        (ObservationSpec(image_size=SIZE, channels=GROUND_TRUTH_CHANNELS), "channels"),
        (ObservationSpec(image_size=SIZE, encoding_version=2), "encoding_version"),
        (ObservationSpec(image_size=SIZE, half_size=2.0), "half_size"),
    ],
)
def test_mismatched_running_configuration_is_refused(exported, running, message):
    _, files, _ = exported
    with pytest.raises(PolicyMismatchError, match=message):
        load_policy(files.metadata, expected=running)


def test_wrong_action_scale_is_refused(exported):
    _, files, config = exported
    with pytest.raises(PolicyMismatchError, match="action scale"):
        load_policy(files.metadata, expected=config.observation_spec, action_scale=5.0)


def test_observation_of_another_size_is_refused_at_act_time(exported):
    _, files, _ = exported
    policy = load_policy(files.metadata)
    with pytest.raises(PolicyMismatchError, match="image_size"):
        policy.act(observation(replace(EnvConfig(), image_size=64), batch=1))


def _copy(files, tmp_path):
    for path in (files.torchscript, files.onnx, files.metadata):
        (tmp_path / path.name).write_bytes(path.read_bytes())
    return tmp_path / files.metadata.name


def test_file_that_is_not_a_policy_is_refused(tmp_path):
    junk = tmp_path / "notes.json"
    junk.write_text('{"hello": 1}')
    with pytest.raises(PolicyFileError, match="not a cfswarm policy"):
        load_policy(junk)
    garbage = tmp_path / "garbage.json"
    garbage.write_bytes(b"\x00\x01 not json")
    with pytest.raises(PolicyFileError, match="not JSON"):
        load_policy(garbage)
    with pytest.raises(PolicyFileError, match="no policy metadata"):
        load_policy(tmp_path / "missing.pt")


def test_other_format_version_is_refused(exported, tmp_path):
    _, files, _ = exported
    sidecar = _copy(files, tmp_path)
    data = json.loads(sidecar.read_text())
    data["format_version"] = 99
    sidecar.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="format version 99"):
        load_policy(sidecar)


def test_altered_or_missing_model_file_is_refused(exported, tmp_path):
    _, files, _ = exported
    sidecar = _copy(files, tmp_path)
    model = tmp_path / files.torchscript.name
    model.write_bytes(model.read_bytes()[:-10])
    with pytest.raises(PolicyFileError, match="sha256"):
        load_policy(sidecar)
    (tmp_path / files.onnx.name).unlink()
    with pytest.raises(PolicyFileError, match="missing"):
        load_policy(sidecar, backend="onnx")


def test_garbage_model_with_matching_hash_is_refused(exported, tmp_path):
    _, files, _ = exported
    sidecar = _copy(files, tmp_path)
    data = json.loads(sidecar.read_text())
    for backend, name in (("torchscript", files.torchscript.name), ("onnx", files.onnx.name)):
        (tmp_path / name).write_bytes(b"definitely not a model")
        import hashlib

        data["files"][backend]["sha256"] = hashlib.sha256(b"definitely not a model").hexdigest()
    sidecar.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="not a TorchScript module"):
        load_policy(sidecar)
    with pytest.raises(PolicyFileError, match="not an ONNX model"):
        load_policy(sidecar, backend="onnx")


def _edited(files, tmp_path, edit):
    sidecar = _copy(files, tmp_path)
    data = json.loads(sidecar.read_text())
    edit(data)
    sidecar.write_text(json.dumps(data))
    return sidecar


@pytest.mark.parametrize("scale", ["fast", None, True, -0.5, float("nan")])
def test_non_numeric_action_scale_is_refused_at_load_naming_file_and_key(exported, tmp_path, scale):
    _, files, _ = exported
    sidecar = _edited(files, tmp_path, lambda data: data["action"].update(scale=scale))
    with pytest.raises(PolicyFileError, match=r"actor\.json: action\.scale is .* must be a positive number"):
        load_policy(sidecar)


def test_non_numeric_action_scale_through_evaluate_is_a_clear_error(exported, tmp_path, capsys):
    from cfswarm.deploy.cli import main

    _, files, _ = exported
    sidecar = _edited(files, tmp_path, lambda data: data["action"].update(scale="fast"))
    assert main(["evaluate", "--policy", str(sidecar), "--configs", "A3T3O2", "--episodes", "1"]) == 2
    out = capsys.readouterr().out
    assert "action.scale" in out and "Traceback" not in out


class _ThreeOutputs(torch.nn.Module):
    """Takes an actor's inputs and answers three numbers per agent: a model that does not fit its sidecar."""

    def forward(self, image, velocity):
        return torch.cat([velocity, image.mean(dim=(1, 2, 3))[:, None]], dim=1)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch >= 2.10 deprecates jit.trace
def test_model_with_the_wrong_output_shape_is_refused_at_load(exported, tmp_path):
    import hashlib

    _, files, _ = exported
    sidecar = _copy(files, tmp_path)
    model = tmp_path / files.torchscript.name
    torch.jit.trace(_ThreeOutputs(), (torch.zeros(2, 3, SIZE, SIZE), torch.zeros(2, 2))).save(str(model))
    data = json.loads(sidecar.read_text())
    data["files"]["torchscript"]["sha256"] = hashlib.sha256(model.read_bytes()).hexdigest()
    sidecar.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match=r"output of shape \(3, 3\).*action\.dim"):
        load_policy(sidecar)


def test_export_given_an_exported_policy_says_so(exported, tmp_path):
    from cfswarm.deploy.cli import main

    _, files, _ = exported
    for path in (files.torchscript, files.metadata):
        assert main(["export", str(path), "--out", str(tmp_path / "again")]) == 2
    assert not (tmp_path / "again.pt").exists()

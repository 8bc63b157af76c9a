"""``oms pose-worker`` / ``oms pose-server`` operator errors: one line, exit status 2."""

import pytest

from global_server import cli
from tests.live_pose_helpers import small_rig, write_model, write_rig


@pytest.fixture
def rig_path(tmp_path):
    rig = small_rig(4)
    return write_rig(
        tmp_path, {"h1": rig.names[:2], "h2": rig.names[2:]}, rig, "tcp://127.0.0.1:45552"
    )


def _error(capsys, argv) -> str:
    assert cli.main([str(a) for a in argv]) == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (
            {"metadata": {"pixel_order": "YUV"}},
            "model metadata 'pixel_order' must be one of RGB, BGR, got 'YUV'",
        ),
        (
            {"out_channels": 13},
            "output 'heatmaps' must be (N, 14, 4, 4) for a 32 px input, got [None, 13, 4, 4]",
        ),
        ({"input_name": "data"}, "model inputs must be exactly ['image'], got ['data']"),
        ({"drop": ("landmarks",)}, "model metadata 'landmarks' must be"),
    ],
)
def test_a_model_that_breaks_the_contract_is_refused_naming_the_field(
    tmp_path, capsys, rig_path, kwargs, field
):
    model = write_model(tmp_path, **kwargs)
    message = _error(capsys, ["pose-worker", "--rig", rig_path, "--host", "h1", "--model", model])
    assert field in message and str(model) in message


def test_worker_operator_errors(tmp_path, capsys, rig_path):
    model = write_model(tmp_path)
    base = ["pose-worker", "--rig", rig_path, "--model", model]
    assert "--host 'h9' is not a [[host]] of" in _error(capsys, [*base, "--host", "h9"])
    assert "--threads must be an integer >= 1, got '0'" in _error(
        capsys, [*base, "--host", "h1", "--threads", "0"]
    )
    assert "ONNX Runtime provider 'tensorrt' is not installed here" in _error(
        capsys, [*base, "--host", "h1", "--provider", "tensorrt"]
    )
    missing = tmp_path / "nope.onnx"
    assert f"--model {missing} does not exist" in _error(
        capsys, ["pose-worker", "--rig", rig_path, "--host", "h1", "--model", missing]
    )


def test_server_operator_errors(tmp_path, capsys, rig_path):
    assert "--deadline-ms must be a number >= 0.1, got 'soon'" in _error(
        capsys, ["pose-server", "--rig", rig_path, "--deadline-ms", "soon"]
    )
    assert "pose stream endpoint 'tcp://*:0': port 0 leaves no next port for detections" in _error(
        capsys, ["pose-server", "--rig", rig_path, "--pose-stream", "tcp://*:0"]
    )

import pytest

from tests.fewt_policy.episodes import write_episodes, write_resnet18_weights


@pytest.fixture
def tiny_data(tmp_path):
    return write_episodes(tmp_path / "data")


@pytest.fixture(scope="session")
def resnet18_weights(tmp_path_factory):
    """A local weight file for the full recipe's pretrained backbone (no download on the test machines)."""
    path = tmp_path_factory.mktemp("weights") / "resnet18.safetensors"
    write_resnet18_weights(path)
    return str(path)

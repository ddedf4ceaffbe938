import pytest

from tests.fewt_policy.episodes import write_episodes


@pytest.fixture
def tiny_data(tmp_path):
    return write_episodes(tmp_path / "data")

import pytest

from tests.helpers.records import sim_record
from workbench.app.record_io import load_record, save_record


@pytest.fixture(scope="session")
def lift_barrier_record(tmp_path_factory):
    """(record, sim TCP positions (T, A, 3), saved .npz path) from six real LiftBarrier-rf steps."""
    rec, tcp = sim_record("LiftBarrier-rf", steps=6)
    path = save_record(rec, tmp_path_factory.mktemp("sim") / "lift_barrier.npz")
    return load_record(path), tcp, path

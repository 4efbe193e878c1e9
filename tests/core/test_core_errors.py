"""Library errors name the input by its field; the CLI shows that field as the flag the user typed."""

from __future__ import annotations

import pickle

import pytest

from gaudp.errors import BadInputError, MismatchError
from tests.helpers.cli import error_of, invoke
from workbench.errors import error_line, flag_for


def test_field_is_named_in_python_and_as_a_flag_on_the_command_line():
    e = BadInputError("expected >= 1, got 0", field="seed_start")
    assert str(e) == "seed_start: expected >= 1, got 0"
    assert error_line(e) == "--seed-start: expected >= 1, got 0"
    assert (
        str(BadInputError("no field here")) == error_line(BadInputError("no field here")) == "no field here"
    )
    assert flag_for("preset_name") == "--preset" and flag_for("max_steps") == "--max-steps"


def test_field_survives_a_process_boundary():
    back = pickle.loads(pickle.dumps(MismatchError("other task", field="data")))
    assert type(back) is MismatchError and back.field == "data" and str(back) == "data: other task"


def test_config_error_reaches_the_user_as_its_flag():
    from gaudp.evaluate.eval import EvalConfig

    with pytest.raises(BadInputError) as ex:
        EvalConfig(task="LiftBarrier-rf", episodes=0)
    assert ex.value.field == "episodes" and str(ex.value).startswith("episodes: ")
    res = invoke(
        ["eval", "--task", "LiftBarrier-rf", "--source", "hold", "--episodes", "0", "--out", "/nonexistent/x"]
    )
    assert error_of(res).startswith("error: --episodes: expected a positive number")

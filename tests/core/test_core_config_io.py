import dataclasses
import json
import os

import pytest

from gaudp.config import from_dict, preset, register_presets, to_dict
from gaudp.errors import BadInputError
from gaudp.io import atomic_path, atomic_write_json


@dataclasses.dataclass
class _Inner:
    width: int = 8
    dims: tuple[int, ...] = (1, 2)


@dataclasses.dataclass
class _Outer:
    name: str = "x"
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    extra: _Inner | None = None


register_presets(_Outer, {"tiny": _Outer(name="tiny"), "cpu": _Outer(name="cpu", inner=_Inner(16, (3,)))})


def test_preset_lookup_and_unknown_name():
    assert preset(_Outer, "cpu").inner.width == 16
    with pytest.raises(BadInputError, match="unknown preset 'huge'.*tiny, cpu"):
        preset(_Outer, "huge")


def test_config_round_trip_nested():
    cfg = _Outer(name="a", inner=_Inner(4, (5, 6)), extra=_Inner(1, ()))
    back = from_dict(_Outer, json.loads(json.dumps(to_dict(cfg))))
    assert back == cfg


def test_config_unknown_key_is_an_error():
    with pytest.raises(BadInputError, match="unknown config keys"):
        from_dict(_Outer, {"nam": "typo"})


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    p = tmp_path / "a.json"
    atomic_write_json(p, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_text('{"v": 2, "half')
            raise RuntimeError("disk full")
    assert json.loads(p.read_text()) == {"v": 1}
    assert [f for f in os.listdir(tmp_path)] == ["a.json"]


def test_checkout_relative_names_a_file_alike_in_two_checkouts(tmp_path):
    from gaudp.io import checkout_relative

    for name in ("clone", "worktree"):
        (tmp_path / name / ".git").mkdir(parents=True)
        (tmp_path / name / "checkpoints" / "gaudp").mkdir(parents=True)
    a = checkout_relative(tmp_path / "clone" / "checkpoints" / "gaudp")
    b = checkout_relative(tmp_path / "worktree" / "checkpoints" / ".." / "checkpoints" / "gaudp")
    assert a == b == "checkpoints/gaudp"
    (tmp_path / "loose").mkdir()
    outside = checkout_relative(tmp_path / "loose")
    assert outside.startswith("/") and outside.endswith("loose")  # no checkout above it: absolute


def test_relative_to_root_names_files_inside_the_root_relative_and_leaves_others_as_given(tmp_path):
    from gaudp.io import relative_to_root

    (tmp_path / "repo" / "checkpoints" / "dp").mkdir(parents=True)
    repo = tmp_path / "repo"
    assert relative_to_root(repo / "checkpoints" / "dp", repo) == "checkpoints/dp"
    assert relative_to_root(repo / "checkpoints" / ".." / "checkpoints" / "dp", repo) == "checkpoints/dp"
    assert relative_to_root(str(tmp_path / "elsewhere"), repo) == str(tmp_path / "elsewhere")
    assert relative_to_root("plans/x.toml", None) == "plans/x.toml"

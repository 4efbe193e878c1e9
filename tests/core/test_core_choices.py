"""gaudp.choices: each option's values in a module that imports nothing, kept equal to the tables that act on
them, and listed in the CLI's help from there."""

import subprocess
import sys

from gaudp.choices import EXPORT_DTYPES, RENDER_PROFILES, TRUNK_DTYPE_CHOICES, listed
from tests.helpers.cli import invoke


def test_the_choices_are_the_keys_of_the_tables_that_act_on_them():
    from gaudp.export import DTYPES
    from gaudp.recon.model import TRUNK_DTYPES
    from gaudp.sim.profiles import PROFILES

    assert set(PROFILES) == set(RENDER_PROFILES)  # --profile's help lists what get_profile accepts
    assert list(DTYPES) == list(EXPORT_DTYPES)
    assert ["auto", *TRUNK_DTYPES] == list(TRUNK_DTYPE_CHOICES)


def test_reading_the_choices_loads_neither_torch_nor_the_simulator():
    code = "import sys, gaudp.choices; print(sorted(m for m in ('torch', 'sapien', 'numpy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_help_lists_each_value_with_its_meaning():
    assert listed(("a", "b")) == "a | b" and listed({"a": "one", "b": "b"}) == "a (one) | b"
    # rich wraps the help inside a box: its borders and line breaks go
    text = " ".join(invoke(["export", "--help"]).output.replace("│", " ").split())
    assert all(name in text for name in EXPORT_DTYPES) and "int8 (each weight row as int8" in text

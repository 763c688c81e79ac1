"""The solver's constants come from one table (toolkit/planner/constants.py) in both backends."""

import importlib
import re

from toolkit.planner import constants


def test_c_header_is_the_tables():
    # csrc/constants.h is written by `python -m toolkit.planner.constants`: regenerate it after a change
    assert constants.HEADER.read_text() == constants.c_header()


def test_python_modules_take_the_tables_values():
    for c in constants.CONSTANTS:
        value = getattr(importlib.import_module(f"toolkit.planner.{c.module}"), c.name)
        assert value == c.value and type(value) is type(c.value), c.name


def test_c_literals_read_back_as_the_same_numbers():
    text = constants.HEADER.read_text()
    for c in constants.CONSTANTS:
        (literal,) = re.findall(rf"^#define {c.c_name} (\S+)$", text, flags=re.M)
        assert (int(literal) if isinstance(c.value, int) else float(literal)) == c.value, c.c_name


def test_the_core_defines_no_constant_of_the_table_itself():
    csrc = constants.HEADER.parent
    for path in sorted(csrc.glob("*.[ch]")):
        if path.name == "constants.h":
            continue
        for c in constants.CONSTANTS:
            assert not re.search(rf"#define\s+{c.c_name}\b", path.read_text()), (path.name, c.c_name)

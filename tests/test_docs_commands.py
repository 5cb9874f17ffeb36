"""Every ``python -m MODULE`` that the README and docs/ tell a user to run names a module of
this project that exists (a renamed or removed command fails here, not on a user's machine)."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("navenv", "agents", "train", "benchmarks")


def _commands() -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for mod in re.findall(r"python -m ([A-Za-z_][\w.]*)", path.read_text()):
            if mod.split(".")[0] in PACKAGES:
                found.setdefault(mod, []).append(path.name)
    return found


def test_the_documented_commands_exist():
    commands = _commands()
    assert {"train", "train.evaluate", "train.tune", "train.priced_base"} <= set(commands)
    missing = {}
    for mod, where in commands.items():
        spec = importlib.util.find_spec(mod)
        # A package runs through its __main__; a module must be a file of this checkout.
        ok = spec is not None and spec.origin is not None and (
            spec.submodule_search_locations is None
            or importlib.util.find_spec(mod + ".__main__") is not None
        )
        if not ok or not Path(spec.origin).resolve().is_relative_to(ROOT):
            missing[mod] = where
    assert not missing, f"documented commands with no module here: {missing}"

"""Plug-ins: modules that register scenarios, uncertainties, channels or policy loaders.

A registration (``navenv.scenarios.register_scenario``, ``navenv.uncertainty.
register_uncertainty``, ``navenv.channels.register_channel``, ``agents.spec.
register_policy_loader``) lives in the process that made it. :func:`load_plugins` imports the
modules that make them, so that a CLI (``--plugin MODULE``, repeatable, in every tool that takes
the environment flags) or a worker process knows the names too:

- modules named explicitly (``--plugin mypkg.navenv_extras``);
- the modules named in the environment variable ``NAVENV_PLUGINS`` (comma-separated), which
  subprocesses inherit, and which :func:`load_plugins` sets for them;
- every entry point of the group ``navenv.plugins`` of the installed distributions (in a
  package's ``pyproject.toml``: ``[project.entry-points."navenv.plugins"] mine =
  "mypkg.navenv_extras"``), loaded once per process.

Importing a module twice does nothing the second time (Python caches modules), so a plug-in
registers at import and every tool may call :func:`load_plugins` freely.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterable

from navenv.errors import InvalidArgumentError

__all__ = ["ENTRY_POINT_GROUP", "ENV_VAR", "load_plugins", "loaded_plugins"]

ENTRY_POINT_GROUP = "navenv.plugins"
ENV_VAR = "NAVENV_PLUGINS"
_loaded: list[str] = []
_entry_points_done = False


def _import(name: str, where: str) -> None:
    try:
        importlib.import_module(name)
    except ImportError as exc:
        raise InvalidArgumentError(
            f"plugin {name!r} ({where}): cannot import it ({exc}); give an importable module "
            "name (installed, or on PYTHONPATH), e.g. --plugin mypkg.navenv_extras"
        ) from exc
    if name not in _loaded:
        _loaded.append(name)


def load_plugins(modules: Iterable[str] = (), *, entry_points: bool = True) -> list[str]:
    """Import ``modules``, those of ``$NAVENV_PLUGINS`` and (once) the ``navenv.plugins`` entry
    points; ``$NAVENV_PLUGINS`` is extended with ``modules`` so that subprocesses load them too.
    Returns every plug-in module loaded in this process so far."""
    global _entry_points_done
    modules = [m.strip() for m in modules if m and m.strip()]
    from_env = [m.strip() for m in os.environ.get(ENV_VAR, "").split(",") if m.strip()]
    for name in from_env:
        _import(name, f"${ENV_VAR}")
    for name in modules:
        _import(name, "--plugin")
    if modules:
        os.environ[ENV_VAR] = ",".join(dict.fromkeys([*from_env, *modules]))
    if entry_points and not _entry_points_done:
        from importlib.metadata import entry_points as _eps

        _entry_points_done = True
        for ep in _eps(group=ENTRY_POINT_GROUP):
            try:
                ep.load()
            except Exception as exc:
                raise InvalidArgumentError(
                    f"plugin entry point {ep.name!r} = {ep.value!r} (group {ENTRY_POINT_GROUP}) "
                    f"failed to load: {exc!r}; fix or uninstall the distribution that declares it"
                ) from exc
            if ep.value not in _loaded:
                _loaded.append(ep.value)
    return list(_loaded)


def loaded_plugins() -> list[str]:
    """The plug-in modules loaded in this process."""
    return list(_loaded)

"""``--set KEY=VALUE``: a world file with some of its keys changed, for one run.

A setting names a key of the world file (:mod:`maslam_testbed.world`'s schema), dotted
for a key inside a mapping (``faults.clutter=1``, ``noise.sensor.sigma=0.1``); a missing
mapping on the way is made; in a list of items with ids (``robots``, ``landmarks``,
``tasks``) the next key is an item's id (``robots.2.sensor.range=4``,
``robots.3.faults.bias=[0.5, 0.0]``, ``landmarks.7.unique=true``): items are changed,
never added or removed (that is an edit of a copy of the file). ``VALUE`` is read as
YAML, as the file would read it (``2``, ``true``, ``lean``, ``[0.3, 0.0]``, ``{bias:
[0.3, 0.0]}``). Settings apply in order, a later one to the same key winning.

The changed world is checked by the loader, whole, as a file is: an error names the file,
the settings and the field, and nothing has run or been written. A run writes the world
it ran as ``<out>/world.yaml`` (:func:`world_text`: the source and the settings in its
first lines, then the world); a DDS testbed reads it from there, and ``./maslam run
--world <out>/world.yaml`` runs it again.
"""

from __future__ import annotations

import copy
import pathlib
from typing import Sequence

import yaml

from .world import World, read_world_data, world_from_dict
from .worldgen import yaml_flow

FILE_NAME = "world.yaml"  # what a run with settings writes into its --out folder


class SettingError(ValueError):
    """A ``--set`` argument that is not ``KEY=VALUE`` or cannot be applied."""


def parse(text: str) -> tuple[tuple[str, ...], object]:
    """``"a.b=VALUE"`` as ``(("a", "b"), value)``, the value read as YAML."""
    key, sep, raw = str(text).partition("=")
    key = key.strip()
    if not sep or not key:
        raise SettingError(f"--set {text!r}: must be KEY=VALUE (e.g. relay_hops=2)")
    path = tuple(key.split("."))
    if any(not part for part in path):
        raise SettingError(f"--set {text!r}: empty key in {key!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        problem = " ".join(str(exc).split())
        raise SettingError(f"--set {text!r}: value is not valid YAML: {problem}") from None
    if value is None:
        raise SettingError(f"--set {text!r}: no value (a key is removed by editing the file)")
    return path, value


def apply(data: dict, settings: Sequence[str]) -> dict:
    """A copy of the parsed world file ``data`` with ``settings`` applied in order."""
    if not isinstance(data, dict):
        raise SettingError("the world file is not a mapping: nothing to set")
    out = copy.deepcopy(data)
    for text in settings:
        path, value = parse(text)
        node, i = out, 0
        while i < len(path) - 1:
            child = node.get(path[i])
            if child is None:
                child = node[path[i]] = {}
            if isinstance(child, list):  # robots, landmarks, tasks: the next key is an id
                if i + 1 >= len(path) - 1:
                    where = ".".join(path[: i + 1])
                    raise SettingError(
                        f"--set {text!r}: {where} is a list: name an item by its id and a "
                        f"key in it ({where}.<id>.<key>), or edit a copy of the file"
                    )
                child = _item_by_id(child, path, i, text)
                i += 1
            if not isinstance(child, dict):
                where = ".".join(path[: i + 1])
                raise SettingError(
                    f"--set {text!r}: {where} is a {type(child).__name__}, not a mapping "
                    "(edit a copy of the file to change it)"
                )
            node, i = child, i + 1
        node[path[-1]] = value
    return out


def _item_by_id(items: list, path: tuple, i: int, text: str) -> dict:
    """The item of the list ``path[i]`` whose ``id`` is ``path[i + 1]``."""
    where = ".".join(path[: i + 1])
    ids = [item.get("id") for item in items if isinstance(item, dict) and "id" in item]
    if len(ids) != len(items):
        raise SettingError(
            f"--set {text!r}: {where} is a list without ids (edit a copy of the file)"
        )
    try:
        wanted = int(path[i + 1])
    except ValueError:
        raise SettingError(
            f"--set {text!r}: an item of {where} is named by its id ({where}.{ids[0]}...), "
            f"got {path[i + 1]!r}"
        ) from None
    for item in items:
        if item.get("id") == wanted:
            return item
    raise SettingError(
        f"--set {text!r}: {where} has no id {wanted} (ids: {', '.join(map(str, ids))})"
    )


def load_with_settings(path, settings: Sequence[str]) -> tuple[World, dict]:
    """The world file at ``path`` with ``settings`` applied and checked, and the changed
    file's data. Raises :class:`SettingError` or :class:`~maslam_testbed.world.WorldError`."""
    data = read_world_data(path)
    changed = apply(data, settings)
    named = f"{path} with --set {' '.join(settings)}"
    return world_from_dict(changed, named), changed


def world_text(data: dict, source, settings: Sequence[str]) -> str:
    """The changed world as a world file, its source and settings in comments first."""
    head = [f"# {source}, with:"] + [f"#   --set {s}" for s in settings]
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=99)
    return "\n".join(head) + "\n" + body


def write_world(out: pathlib.Path, data: dict, source, settings: Sequence[str]) -> pathlib.Path:
    """Write :func:`world_text` to ``<out>/world.yaml``; its path."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    target = out / FILE_NAME
    target.write_text(world_text(data, source, settings), encoding="utf-8")
    return target


def normalised(settings: Sequence[str]) -> list:
    """The settings as ``key=value`` with the value as YAML reads it (a Monte Carlo's
    record: two spellings of one setting compare equal)."""
    out = []
    for text in settings:
        path, value = parse(text)
        out.append(f"{'.'.join(path)}={yaml_flow(value)}")
    return out

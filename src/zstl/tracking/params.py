"""The params a stage run logs: params.yaml flattened to dotted names, and the stage's share of
them, which the stage's ``params:`` in ``dvc.yaml`` names (the one place they are listed)."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import yaml

from zstl.tracking.project import repo_root


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings as one level with dotted keys."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def select(flat: Mapping[str, Any], sections: Sequence[str] | None) -> dict[str, Any]:
    """The entries of ``flat`` named by ``sections``: a key or a prefix ending at a dot; all of
    them where ``sections`` is None (``stage_params`` outside a DVC project)."""
    if sections is None:
        return dict(flat)
    return {k: v for k, v in flat.items() if any(k == s or k.startswith(f"{s}.") for s in sections)}


def stage_params(stage: str) -> tuple[str, ...] | None:
    """The keys of params.yaml that ``stage`` lists under ``params:`` in the ``dvc.yaml`` of the
    DVC project it runs in (``repo_root``: ``DVC_ROOT``, set by DVC, else found from the working
    directory up); None where that project has no ``dvc.yaml`` or it has no such stage."""
    dvc_yaml = repo_root() / "dvc.yaml"
    if not dvc_yaml.is_file():
        return None
    stages = (yaml.safe_load(dvc_yaml.read_text()) or {}).get("stages") or {}
    if stage not in stages:
        return None
    # An entry that is a mapping names keys of another params file, which the run does not log.
    return tuple(key for key in stages[stage].get("params") or () if isinstance(key, str))

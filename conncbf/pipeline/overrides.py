"""Override checks: refuse, in one line, what Hydra would accept silently."""

from __future__ import annotations

from typing import Any

from omegaconf import OmegaConf

from conncbf.pipeline.config import Config, config_groups, paper_configs


def check_overrides(overrides: list[str]) -> None:
    """Refuse what Hydra would accept silently (one line, :class:`~conncbf.errors.ConnCBFError`):

    * ``paper=<name>`` naming no experiment (the group is optional, so Hydra ignores a typo);
    * ``+key=value`` / ``++key=value`` adding a key the structured schema does not have
      (``+`` opens the closed schema: the run would go on, with a changed hash, doing nothing).
    """
    import difflib

    from hydra.core.override_parser.overrides_parser import OverridesParser

    from conncbf.errors import ConnCBFError

    schema = OmegaConf.structured(Config)
    for o in OverridesParser.create().parse_overrides(overrides=list(overrides)):
        key = o.get_key_element().lstrip("+~")
        if key.startswith("hydra"):
            continue
        if key == "paper" and o.value() is not None and not o.is_delete():
            names = paper_configs()
            vals = list(o.sweep_string_iterator()) if o.is_sweep_override() else [o.get_value_element_as_str()]
            for v in vals:
                if v not in names and v != "null":
                    raise ConnCBFError(f"paper={v}: unknown experiment; available: {', '.join(names)}")
        if not (o.is_add() or o.is_force_add()) or key in config_groups():
            continue
        node: Any = schema
        for i, part in enumerate(key.split(".")):
            if not OmegaConf.is_dict(node):
                break  # below a list or a leaf: Hydra itself reports it
            typ = OmegaConf.get_type(node)
            if part not in node:
                if typ is dict:  # an open mapping (none in the schema today)
                    break
                where = ".".join(key.split(".")[:i])
                close = difflib.get_close_matches(part, [str(k) for k in node], n=1)
                hint = f" (did you mean {where + '.' if where else ''}{close[0]}?)" if close else ""
                raise ConnCBFError(f"{key}: no such key in the config{hint}; `+` cannot add keys to its schema")
            node = node[part]

"""Template case files (``pft new KIND [FILE]``).

A template lists every key of its kind with its default and a comment (type,
range or options, what it does).  Where a key has no default (the slope of a
chute, the base of a sweep), the kind's module gives an example value in its
optional ``TEMPLATE`` (``{section: {key: value}}``, and ``"notes"``: comment
lines for the header).
"""

from __future__ import annotations

import copy

from .tomlout import case_text

__all__ = ["template_data", "template_text"]


def template_data(module, schema) -> dict:
    """The defaults of every section, overlaid with the module's ``TEMPLATE`` values."""
    data = {sec: {k: (None if spec.required else copy.deepcopy(spec.default))
                  for k, spec in keys.items()} for sec, keys in schema.items()}
    for sec, values in getattr(module, "TEMPLATE", {}).items():
        if sec == "notes":
            continue
        if isinstance(values, dict) and sec in data:
            data[sec].update(copy.deepcopy(values))
        else:
            data[sec] = values
    return data


def template_text(kind: str, module, schema, filename="case.toml") -> str:
    data = template_data(module, schema)
    header = [f"A template case of kind {kind!r}, written by `pft new {kind}`.",
              "Every key is listed with its default; a commented key is not set (one of",
              "its alternatives is, or its value is derived).  Edit, then run:",
              f"  pft run {filename}",
              "`pft keys " + kind + "` lists the same keys."]
    notes = getattr(module, "TEMPLATE", {}).get("notes", [])
    if notes:
        header += [""] + list(notes)
    return case_text(kind, data, schema, header)

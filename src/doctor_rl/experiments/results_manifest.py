"""A results folder's manifest: its variants and their settings, as a table in its README.

A folder that holds many variants of one experiment (E2 holds every alignment run since
0.1) keeps one sub-folder per variant and a ``manifest.json`` beside its README.md::

    {"result_file": "alignment.json",
     "columns": {"task": "task", "seeds": "seeds", ...},
     "variants": [{"folder": "v01/umaze", "version": "0.1",
                   "question": "what this run asked",
                   "options": ["--steps 20000", "--discount 0.99"]}, ...]}

``columns`` maps a key of each variant's result file to its column title: the settings
come from the file the run wrote, not from its folder's name. ``options`` are the
training or evaluation options the run set that its result file does not record as a
key; each must occur verbatim in the file's recorded ``command``, so the table cannot
claim a setting the run did not use. ``doctor-rl results`` writes the table into the
folder's README (below the marker) and refuses a manifest that lists a missing folder,
leaves a variant folder out, or names an option its command does not hold.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from doctor_rl.core.records import RecordError, read_json_object, require_keys

MANIFEST = "manifest.json"


def _text(value: Any) -> str:
    if isinstance(value, list):
        return ", ".join(_text(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    if value is None:
        return "—"
    return str(value).replace("|", "\\|").replace("\n", " ")


def _variant_row(folder: Path, path: Path, variant: dict[str, Any], spec: dict[str, Any]) -> str:
    require_keys(variant, path, "folder", "version", "question", "options")
    result = folder / str(variant["folder"]) / str(spec["result_file"])
    if not result.is_file():
        raise RecordError(f"{path}: variant {variant['folder']!r}: {result} does not exist")
    record = read_json_object(result)
    command = record.get("command", "")
    options = variant["options"]
    if not isinstance(options, list) or not all(isinstance(o, str) for o in options):
        raise RecordError(
            f"{path}: variant {variant['folder']!r}: 'options' must be a list of strings"
        )
    for option in options:
        if not isinstance(command, str) or option not in command:
            raise RecordError(
                f"{path}: variant {variant['folder']!r}: option {option!r} is not in the "
                f"command {result} records ({command!r})"
            )
    name = str(variant["folder"])
    cells = [f"[`{name}/`]({name}/)", _text(variant["version"]), _text(variant["question"])]
    cells += [_text(record.get(key)) for key in spec["columns"]]
    cells.append(" ".join(f"`{o}`" for o in options) or "—")
    return "| " + " | ".join(cells) + " |"


def _listed_everywhere(folder: Path, path: Path, spec: dict[str, Any]) -> None:
    listed = {str(v["folder"]) for v in spec["variants"]}
    found = {
        str(p.parent.relative_to(folder))
        for p in folder.rglob(str(spec["result_file"]))
        if p.parent != folder
    }
    missing = sorted(found - listed)
    if missing:
        raise RecordError(f"{path}: variant folders not in the manifest: {', '.join(missing)}")


def variants_table(folder: Path) -> list[str]:
    """The README lines for ``folder``'s manifest (none when it has no manifest)."""
    path = folder / MANIFEST
    if not path.is_file():
        return []
    spec = read_json_object(path)
    require_keys(spec, path, "result_file", "columns", "variants")
    if not isinstance(spec["columns"], dict) or not isinstance(spec["variants"], list):
        raise RecordError(f"{path}: 'columns' must be an object and 'variants' a list")
    _listed_everywhere(folder, path, spec)
    titles = ["variant", "version", "what it asked", *spec["columns"].values(), "options set"]
    lines = [
        "## Variants",
        "",
        f"From [`{MANIFEST}`]({MANIFEST}); the settings are read from each variant's "
        f"`{spec['result_file']}`, and every option shown is in the command it records.",
        "",
        "| " + " | ".join(titles) + " |",
        "|" + "---|" * len(titles),
    ]
    lines += [_variant_row(folder, path, v, spec) for v in spec["variants"]]
    return [*lines, ""]

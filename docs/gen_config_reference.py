"""The configuration reference page, written from ``conf/`` and the typed configs at every docs build.

An mkdocs hook (``hooks:`` in ``mkdocs.yml``): :func:`on_files` adds the generated page
``reference/configuration.md`` to the site without writing a file into the repository. The
top-level keys come from :class:`eant_torch.run.config.RunConfig` (name, type, default and the
comment beside each field); every group's components from the schema that
:func:`eant_torch.run.config.schema_of` derives from the class's keyword-only constructor; every
preset (``conf/<group>/<name>.yaml``) with its leading comment and the keys it sets, each with
its comment. ``python docs/gen_config_reference.py`` prints the page.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import sys
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
PAGE = "reference/configuration.md"
GROUP_ORDER = ("experiment", "task", "exploitation", "mutation", "initial_structure", "executor")


def _cell(text: Any) -> str:
    """A value or comment as one markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ").strip()


def _markdown(text: str) -> str:
    """A docstring's reStructuredText roles and double backticks as markdown code."""
    text = re.sub(r":\w+:`~?([^`]+)`", lambda m: f"`{m.group(1).rsplit('.', 1)[-1]}`", text)
    return text.replace("``", "`")


def _value(value: Any) -> str:
    if value is None:
        return "`null`"
    if isinstance(value, str):
        return f"`{_cell(value)}`"
    if isinstance(value, dict) and not value:
        return "`{}`"
    return f"`{_cell(yaml.safe_dump(value, default_flow_style=True, width=10_000).strip().removesuffix('...').strip())}`"


@dataclasses.dataclass
class Preset:
    """One ``conf/<group>/<name>.yaml``: its leading comment, its defaults list and the keys it sets."""

    name: str
    about: str
    defaults: list[Any]
    keys: list[tuple[str, Any, str]]  # (dotted key, value, comment)


def read_preset(path: Path) -> Preset:
    """Parse a preset file: values with PyYAML, the comments beside them by line."""
    text = path.read_text()
    data = yaml.safe_load(text) or {}
    lines = text.splitlines()
    about: list[str] = []
    for line in lines:
        if line.startswith("#"):
            if not line.startswith("# @package"):
                about.append(line.lstrip("#").strip())
        elif line.strip() and not line.startswith(("defaults:", "  - ", "- ")):
            break
    comments: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    for line in lines:
        match = re.match(r"^(\s*)([A-Za-z_][\w.]*|/[\w/]+|\S+)\s*:(.*)$", line)
        if not match or line.lstrip().startswith(("#", "-")):
            continue
        indent, key, rest = len(match.group(1)), match.group(2), match.group(3)
        while stack and stack[-1][0] >= indent:
            stack.pop()
        stack.append((indent, key))
        if "#" in rest:
            comments[".".join(k for _, k in stack)] = rest.split("#", 1)[1].strip()
    keys: list[tuple[str, Any, str]] = []

    def walk(node: Any, prefix: str) -> None:
        for key, value in node.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict) and value and name != "defaults":
                walk(value, f"{name}.")
            elif name != "defaults":
                keys.append((name, value, comments.get(name, "")))

    walk(data, "")
    return Preset(name=path.stem, about=" ".join(about), defaults=list(data.get("defaults", [])), keys=keys)


def _field_comments(cls: type) -> dict[str, str]:
    """The ``# comment`` beside each field of a dataclass, read from its source."""
    try:
        lines, start = inspect.getsourcelines(cls)
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    for line in lines:
        match = re.match(r"^\s+(\w+)\s*:[^#]*#\s*(.*)$", line)
        if match:
            out[match.group(1)] = match.group(2).strip()
    return out


def _type_name(kind: Any) -> str:
    text = getattr(kind, "__name__", None) or str(kind)
    return text.replace("typing.", "").replace("Optional[", "").rstrip("]") + (" or null" if "Optional" in str(kind) else "")


def _typed_config() -> Any:
    """:mod:`eant_torch.run.config`, or None where it does not import (then the page comes from conf/ alone)."""
    sys.path.insert(0, str(ROOT))
    try:
        from eant_torch.run import config
    except Exception:  # the page still lists conf/; the API reference shows the import error
        return None
    return config if hasattr(config, "schema_of") and hasattr(config, "RunConfig") else None


def top_level_section(config: Any) -> list[str]:
    """The top-level keys: RunConfig's fields where it exists, else ``conf/config.yaml``'s keys."""
    out = ["## Top-level keys", "",
           "Set on the command line as `key=value` (`python train.py population=10`), or in an experiment preset.", ""]
    yaml_keys = {k: (v, c) for k, v, c in read_preset(CONF / "config.yaml").keys if not k.startswith("hydra.")}
    out += ["| key | type | default | what it does |", "|---|---|---|---|"]
    if config is not None:
        comments = _field_comments(config.RunConfig)
        for field in dataclasses.fields(config.RunConfig):
            if field.name in getattr(config, "GROUPS", ()) or field.name == "neat":
                continue
            default = None if field.default is dataclasses.MISSING else field.default
            comment = comments.get(field.name) or yaml_keys.get(field.name, (None, ""))[1]
            out.append(f"| `{field.name}` | {_cell(_type_name(field.type))} | {_value(default)} | {_cell(comment)} |")
    else:
        for key, (value, comment) in yaml_keys.items():
            out.append(f"| `{key}` | | {_value(value)} | {_cell(comment)} |")
    return out + [""]


def _sentence_about(doc: str, key: str) -> str:
    """The docstring's first sentence that names ``key`` (as ``key`` or ``key=...``), else ''."""
    text = " ".join(doc.split())
    for sentence in re.split(r"(?<=[.;])\s+(?=[A-Z`:])", text):
        if re.search(rf"``{re.escape(key)}(``|=)", sentence):
            return _markdown(sentence)
    return ""


def component_section(config: Any, group: str) -> list[str]:
    """Every key of the classes a group may name: its default (from the constructor) and what it does
    (the comment beside it in a preset of the group, else the class docstring's sentence naming it)."""
    names = getattr(config, "COMPONENTS", {}).get(group, {}) if config is not None else {}
    comments: dict[str, str] = {}
    for path in sorted((CONF / group).glob("*.yaml")):
        for key, _, comment in read_preset(path).keys:
            if len(comment) > len(comments.get(key, "")):  # the fullest of the presets' comments
                comments[key] = comment
    out: list[str] = []
    for name, target in names.items():
        module, _, qualname = target.rpartition(".")
        try:
            cls = getattr(__import__(module, fromlist=[qualname]), qualname)
            schema = config.schema_of(cls)
        except Exception:
            continue
        doc = _markdown((inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " "))
        out += [f"### `{name}`: `{target}`", "", doc, "",
                "| key | default | what it does |", "|---|---|---|"]
        full_doc = inspect.getdoc(cls) or ""
        for field in dataclasses.fields(schema):
            if field.name == "_target_":
                continue
            if field.default is not dataclasses.MISSING:
                default = "required" if field.default == "???" else _value(field.default)
            elif field.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                default = _value(field.default_factory())  # type: ignore[misc]
            else:
                default = "required"
            about = comments.get(field.name) or _sentence_about(full_doc, field.name)
            out.append(f"| `{group}.{field.name}` | {default} | {_cell(about)} |")
        out.append("")
    return out


def presets_section(group: str) -> list[str]:
    """Every preset of a group: what it is and the keys it sets."""
    out: list[str] = []
    for path in sorted((CONF / group).glob("*.yaml")):
        preset = read_preset(path)
        choose = f"+experiment={preset.name}" if group == "experiment" else f"{group}={preset.name}"
        out += [f"### `{choose}`", "", preset.about or "(no description)", ""]
        defaults = [d for d in preset.defaults if d != "_self_"]
        if defaults:
            listed = ", ".join(_value(d) for d in defaults)
            out += [f"Builds on: {listed}.", ""]
        if preset.keys:
            out += ["| key | value | comment |", "|---|---|---|"]
            for key, value, comment in preset.keys:
                shown = key if group == "experiment" else f"{group}.{key}"
                out.append(f"| `{shown}` | {_value(value)} | {_cell(comment)} |")
            out.append("")
    return out


def page() -> str:
    """The whole reference page as markdown."""
    config = _typed_config()
    out = ["# Configuration reference", "",
           "Generated from `conf/` and the typed configs (`eant_torch/run/config.py`) at every docs build "
           "(`docs/gen_config_reference.py`). A run's whole resolved configuration: "
           "`python train.py +experiment=cmaes_few --cfg=job`.", ""]
    out += top_level_section(config)
    for group in GROUP_ORDER:
        if not (CONF / group).is_dir():
            continue
        title = "Experiments" if group == "experiment" else f"Group `{group}/`"
        out += [f"## {title}", ""]
        if group != "experiment":
            out += [f"Chosen with `{group}=<preset>`; any key below can be set as `{group}.<key>=value`.", ""]
            out += component_section(config, group)
            out += ["### Presets", ""] if any((CONF / group).glob("*.yaml")) else []
        out += [line.replace("### ", "#### ", 1) if group != "experiment" and line.startswith("### ") else line
                for line in presets_section(group)]
    return "\n".join(out) + "\n"


def on_files(files: Any, config: Any) -> Any:
    """mkdocs hook: add the generated page to the site's files."""
    from mkdocs.structure.files import File

    files.append(File.generated(config, PAGE, content=page()))
    return files


if __name__ == "__main__":
    print(page())

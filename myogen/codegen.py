"""Code generation: a :class:`~myogen.quantize.FixedModel` → C via Jinja2.

The generated directory holds ``myogen_model.h`` (tables), ``myogen.h``
(interface) and ``myogen.c`` (predictor), plus ``fixed_model.json`` (the
integer model, for the record). Output is deterministic: the same model
gives byte-identical files.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import jinja2

from .quantize import FixedModel
from .resources import data_dir

TEMPLATES = {
    "myogen_model.h": "myogen_model.h.j2",
    "myogen.h": "myogen.h.j2",
    "myogen.c": "myogen.c.j2",
}
C_FILES = tuple(TEMPLATES)


def _c_int32(value: int) -> str:
    """An int32 literal that is valid C for every value (INT32_MIN included)."""
    if value == -(1 << 31):
        return "(-2147483647 - 1)"
    return f"({value})" if value < 0 else str(value)


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(data_dir("templates"))),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.globals["c_int32"] = _c_int32
    return env


def render(model: FixedModel) -> dict[str, str]:
    """File name → text of every generated file."""
    env = _environment()
    files = {name: env.get_template(tpl).render(m=model) for name, tpl in TEMPLATES.items()}
    files["fixed_model.json"] = model.to_json()
    return files


def write_generated(model: FixedModel, out_dir: str | Path) -> Path:
    """Write the generated directory atomically (replacing ``out_dir`` if it exists)."""
    out_dir = Path(out_dir)
    files = render(model)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".generated-", dir=out_dir.parent))
    try:
        for name, text in files.items():
            (tmp / name).write_text(text)
        if out_dir.exists():
            old = out_dir.with_name(out_dir.name + ".old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir

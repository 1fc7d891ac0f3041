"""What every report of the lab shares: atomic writes, PNG figures embedded in offline HTML, strict JSON.

- :func:`write_text_atomic` / :func:`write_texts_atomic`: a new temporary file beside each target,
  moved into place, so a reader never sees a half-written file and a failure leaves none behind;
- :func:`png_bytes` (a matplotlib figure as PNG), :func:`png_data_uri` and :func:`figures_html`
  (``<figure>`` blocks with the PNGs inside the page: the reports need no network);
- :func:`strict_json_loads`: JSON with duplicate keys, ``NaN`` and ``Infinity`` rejected (the rules
  of LOG_FORMAT.md's sidecars and DIAGNOSIS.md's valve.json), raising ``ValueError``.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import secrets
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


def _temp_beside(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


def write_texts_atomic(texts: Mapping[Path, str]) -> list[Path]:
    """Write every ``{path: text}`` to a temporary file beside it, then move them all into place.

    Nothing is moved until every temporary is written; on any failure the temporaries are
    removed (files already moved stay, each complete). Returns the paths in order.
    """
    temps: list[tuple[Path, Path]] = []
    try:
        for path, text in texts.items():
            tmp = _temp_beside(Path(path))
            temps.append((tmp, Path(path)))
            with open(tmp, "x", encoding="utf-8") as f:
                f.write(text)
        for tmp, path in temps:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    return [path for _, path in temps]


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to a new temporary file beside ``path`` (mode per the umask), then move it there."""
    write_texts_atomic({Path(path): text})


def png_bytes(fig, dpi: int = 90) -> bytes:
    """A matplotlib figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def png_data_uri(png: bytes) -> str:
    """``data:image/png;base64,...`` for an ``<img src>``."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def figures_html(figures: Iterable[tuple[str, bytes]]) -> str:
    """``<figure>`` blocks of (caption, PNG bytes), the images inside the page."""
    e = html.escape
    return "".join(
        f'<figure><img src="{png_data_uri(png)}" alt="{e(cap)}"><figcaption>{e(cap)}</figcaption></figure>'
        for cap, png in figures
    )


def unique_keys(pairs: list[tuple[str, Any]]) -> dict:
    """``object_pairs_hook`` that refuses a key given twice in one JSON object."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r} in a JSON object")
        out[key] = value
    return out


def reject_constant(name: str) -> None:
    """``parse_constant`` that refuses ``NaN``, ``Infinity`` and ``-Infinity``."""
    raise ValueError(f"{name} is not valid JSON (JSON has no NaN or Infinity)")


def strict_json_loads(text: str) -> Any:
    """``json.loads`` refusing duplicate keys, NaN and Infinity (``json.JSONDecodeError`` / ``ValueError``)."""
    return json.loads(text, object_pairs_hook=unique_keys, parse_constant=reject_constant)

"""The dashboard's "Diagnose" tab: upload runs (or use this session's recording), diagnose them
in the background with progress, see the verdict, the numbers and the key plots; and the
lesson-style mystery plant: the server draws a hidden effect, the student finds it.
"""

from __future__ import annotations

import base64
import html
import io
import random
import re
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

import numpy as np

from lab.errors import LabError
from lab.sim.mystery import draw_mystery

MAX_UPLOAD_BYTES = 20_000_000  #: per file (a 40 s, 500 Hz run is about 6 MB)
MAX_RUNS = 12
_FIGURE = re.compile(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)" alt="([^"]*)"')
_NAME = re.compile(r"^[A-Za-z0-9_.\- ]{1,120}$")


def report_figures(html: str) -> list[tuple[bytes, str]]:
    """(PNG bytes, caption) of every figure embedded in a diagnosis report.html."""
    return [(base64.b64decode(data), caption) for data, caption in _FIGURE.findall(html)]


class DiagnosePanel:
    """Built inside a tab of a :class:`~lab.dashboard.app.SessionView`."""

    def __init__(self, view) -> None:
        self.view = view
        gui = view.client.gui
        self.folder = Path(tempfile.mkdtemp(prefix="lab-diagnose-"))
        self.busy = False
        gui.add_markdown(
            "Upload runs in LOG_FORMAT.md (each CSV with its JSON sidecar, or a zip as *Record* downloads), "
            "or use this session's recording; then **Diagnose**. Limits: 20 MB a file, 12 runs."
        )
        self.upload = gui.add_upload_button("Upload a run (CSV, JSON or zip)", mime_type="*/*")
        self.upload.on_upload(lambda _: self._on_upload())
        gui.add_button("Add this session's recording").on_click(lambda _: self.add_recording())
        gui.add_button("Clear the runs").on_click(lambda _: self.clear())
        self.files = gui.add_markdown("*No runs yet.*")
        self.go = gui.add_button("Diagnose", color="green")
        self.go.on_click(lambda _: self.start())
        self.progress = gui.add_markdown("")
        self.result = gui.add_markdown("")
        self.images = []
        with gui.add_folder("Mystery plant", expand_by_default=False):
            gui.add_markdown(
                "The server hides an unmodelled effect in your plants. Record runs (Lab tab → Record, or "
                "*Add this session's recording*), diagnose them, then reveal."
            )
            gui.add_button("Start a mystery plant").on_click(lambda _: self.start_mystery())
            gui.add_button("Reveal the hidden effect").on_click(lambda _: self.reveal())
            self.mystery_text = gui.add_markdown("")

    # --- runs -------------------------------------------------------------------------------

    def runs(self) -> list[Path]:
        return sorted(self.folder.glob("*.csv"))

    def _show_files(self) -> None:
        runs = self.runs()
        self.files.content = ("**Runs:** " + ", ".join(p.name for p in runs)) if runs else "*No runs yet.*"

    def _refuse(self, why: str) -> None:
        self.view.client.add_notification("File refused", why, color="red", auto_close_seconds=8.0)

    def add_file(self, name: str, content: bytes) -> None:
        """Keep one uploaded file (a CSV, a JSON sidecar, or a zip of them); refusals are notified."""
        name = Path(name).name
        if not _NAME.match(name):
            return self._refuse(f"{name!r}: use letters, digits, '_', '-', '.' in file names")
        if len(content) > MAX_UPLOAD_BYTES:
            return self._refuse(f"{name}: {len(content) / 1e6:.1f} MB is over the {MAX_UPLOAD_BYTES / 1e6:.0f} MB limit")
        suffix = Path(name).suffix.lower()
        if suffix == ".zip":
            try:
                with zipfile.ZipFile(io.BytesIO(content)) as z:
                    members = [m for m in z.infolist() if Path(m.filename).suffix.lower() in (".csv", ".json")]
                    if sum(m.file_size for m in members) > 5 * MAX_UPLOAD_BYTES:
                        return self._refuse(f"{name}: the zip unpacks to more than {5 * MAX_UPLOAD_BYTES / 1e6:.0f} MB")
                    for m in members:
                        self.add_file(Path(m.filename).name, z.read(m))
            except zipfile.BadZipFile:
                return self._refuse(f"{name}: not a zip file")
        elif suffix in (".csv", ".json"):
            if suffix == ".csv" and len(self.runs()) >= MAX_RUNS and not (self.folder / name).exists():
                return self._refuse(f"{name}: at most {MAX_RUNS} runs at once; clear some first")
            (self.folder / name).write_bytes(content)
        else:
            return self._refuse(f"{name}: expected a .csv run, its .json sidecar, or a .zip of them")
        self._show_files()

    def _on_upload(self) -> None:
        f = self.upload.value
        self.add_file(f.name, f.content)

    def add_recording(self) -> None:
        data = self.view.recording_zip()
        n = len(self.runs())
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            for m in z.infolist():
                stem, suffix = Path(m.filename).stem, Path(m.filename).suffix
                (self.folder / f"session{n}_{stem}{suffix}").write_bytes(z.read(m))
        self._show_files()

    def clear(self) -> None:
        for p in self.folder.iterdir():
            p.unlink()
        self._show_files()
        self.result.content = self.progress.content = ""

    # --- diagnosis ----------------------------------------------------------------------------

    def start(self) -> None:
        runs = self.runs()
        if self.busy:
            return
        if not runs:
            return self._refuse("upload a run first (or add this session's recording)")
        self.busy = True
        self.go.disabled = True
        threading.Thread(target=self._work, args=(runs,), name="lab-diagnose", daemon=True).start()

    def _work(self, runs: list[Path]) -> None:
        from lab.diagnosis.core import diagnose

        out = self.folder / "out"
        try:
            result = diagnose(
                runs,
                out_dir=out,
                progress=lambda msg: setattr(self.progress, "content", f"*{msg}*"),
                known=self.view.known_effects(),  # against the plant the student knows, not the paper's ideal
            )
        except (LabError, ValueError) as e:
            self.progress.content = ""
            self._refuse(str(e).splitlines()[0])
        except Exception as e:  # the server carries on whatever a diagnosis does
            self.progress.content = ""
            self._refuse(f"the diagnosis failed: {e}")
        else:
            self.progress.content = "*done*"
            self.view.engine.last_diagnosis = result  # what a lesson's objective reads
            self.show(result, out)
        finally:
            self.busy = False
            self.go.disabled = False

    def show(self, result: dict, out: Path) -> None:
        """The verdict, the baseline it is against, the candidates' table and the key plots with
        their full captions, all in this tab (full width); the report downloads too."""
        v = result["verdict"]
        where = result.get("where", {})
        nominal = result.get("nominal") or {}
        known = ", ".join(k.get("spec", k.get("effect", "?")) for k in nominal.get("known", [])) or "none"
        joints = ", ".join(map(str, v["joints"])) or "-"
        self.result.content = (
            f"### Verdict: **{v['effect']}** (joints {joints}, shrink {v.get('shrink', 0.0):.2f})\n\n"
            + (
                f"**Compared against:** {nominal.get('model', 'the nominal model')}; known effects: {known}.\n\n"
                if nominal
                else ""
            )
            + f"**Where:** {where.get('subsystem', '-')}, joints {where.get('joints', [])}, band {where.get('band_hz', '-')} Hz, "
            f"{where.get('condition', '')}\n\n**Gap** ({result['gap']['metric']}): {result['gap']['total']:.3f} · "
            f"validation: {result['validation']}"
        )
        rows = "".join(
            f"<tr><td>{html.escape(str(c['effect']))}</td><td>{', '.join(map(str, c['joints'])) or '-'}</td>"
            f"<td>{c['gap_before']:.3f}</td><td>{c['gap_after']:.3f}</td><td>{c['shrink']:.2f}</td>"
            f"<td>{'yes' if c['significant'] else 'no'}</td></tr>"
            for c in result.get("candidates", [])
        )
        table = (
            '<table style="width:100%;border-collapse:collapse;font-size:0.85em" cellpadding="3">'
            '<tr style="text-align:left;border-bottom:1px solid #999"><th>effect</th><th>joints</th><th>gap before</th>'
            f"<th>gap after</th><th>shrink</th><th>significant</th></tr>{rows}</table>"
        )
        for img in self.images:
            img.remove()
        self.images = []
        gui = self.view.client.gui
        order = self.result.order
        report = out / "report.html"
        figures = report_figures(report.read_text()) if report.exists() else []
        with self.view.diagnose_tab:  # called from the worker thread: name the tab, or it lands below the tabs
            self.images.append(gui.add_html(table, order=order + 0.001))
            from matplotlib.image import imread

            for k, (png, caption) in enumerate(figures[:3], start=1):
                rgba = imread(io.BytesIO(png), format="png")
                image = (np.asarray(rgba)[..., :3] * 255).astype(np.uint8)
                self.images.append(gui.add_image(image, order=order + 0.001 * (2 * k)))
                self.images.append(gui.add_markdown(f"*Figure {k}. {caption}*", order=order + 0.001 * (2 * k + 1)))
        if report.exists():
            self.view.client.send_file_download("diagnosis_report.html", report.read_text().encode())

    # --- mystery ------------------------------------------------------------------------------

    def start_mystery(self) -> None:
        seed = random.SystemRandom().randrange(2**31 - 1)
        self.view.set(mystery_seed=seed)
        self.mystery_text.content = "*A hidden effect is in your plants now. Record, diagnose, then reveal.*"

    def reveal(self) -> None:
        seed = self.view.engine.settings.mystery_seed
        self.mystery_text.content = "*No mystery plant running.*" if seed < 0 else f"**{draw_mystery(seed).reveal()}**"

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)

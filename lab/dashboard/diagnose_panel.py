"""The dashboard's "Diagnose" tab: upload runs (or use this session's recording), diagnose them
in the background with progress, see the verdict, the numbers and the key plots; and the
lesson-style mystery plant: the server draws a hidden effect, the student finds it.
"""

from __future__ import annotations

import base64
import html
import io
import os
import random
import re
import shutil
import tempfile
import threading
import zipfile
import zlib
from pathlib import Path

import numpy as np

from lab.dashboard.intake import MAX_UPLOAD_BYTES, guard_uploads
from lab.errors import LabError, LogFormatError
from lab.sim.mystery import draw_mystery, mystery_effects, seed_among

MAX_RUNS = 12  #: runs (CSV files) a session holds at once
MAX_SESSION_FILES = 2 * MAX_RUNS  #: files on disk per session, whatever their names (a run is a CSV + its JSON)
MAX_SESSION_BYTES = 100_000_000  #: bytes on disk per session (12 runs of 40 s at 500 Hz are about 72 MB)
MAX_ZIP_ENTRIES = 2 * MAX_RUNS  #: entries of one zip, counted from its end record before anything is read
MAX_ZIP_BYTES = MAX_SESSION_BYTES  #: bytes one zip may unpack to, counted as it is read
FOLDER_PREFIX = f"lab-diagnose-{os.getpid()}-"  #: this server's session folders in the temp directory
#: Diagnoses that run at once in this server process (behind deploy/'s nginx, each process has its
#: own): one takes a core and up to ~0.8 GB for a few to tens of seconds, so a class pressing
#: Diagnose together queues (the simulations keep the other core)
DIAGNOSES_AT_ONCE = max(1, (os.cpu_count() or 2) - 1)
_SLOTS = threading.BoundedSemaphore(DIAGNOSES_AT_ONCE)
_QUEUE_LOCK = threading.Lock()
_queued = 0  #: sessions waiting for a slot
_CHUNK = 1 << 16
_FIGURE = re.compile(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)" alt="([^"]*)"')
_NAME = re.compile(r"^[A-Za-z0-9_.\- ]{1,120}$")
_OURS = re.compile(r"lab-diagnose-(\d+)-")


class Refused(Exception):
    """An upload or a file that the session does not keep (the message says why, in one line)."""


class _Cancelled(BaseException):
    """Raised inside a diagnosis of a closed session (a BaseException: no ``except Exception`` stops it)."""


def report_figures(html: str) -> list[tuple[bytes, str]]:
    """(PNG bytes, caption) of every figure embedded in a diagnosis report.html."""
    return [(base64.b64decode(data), caption) for data, caption in _FIGURE.findall(html)]


def sweep_stale_folders() -> list[Path]:
    """Remove the session folders that servers of this user, no longer running, left behind."""
    removed = []
    for entry in Path(tempfile.gettempdir()).glob("lab-diagnose-*"):
        m = _OURS.match(entry.name)
        try:
            if not m or not entry.is_dir() or entry.is_symlink() or entry.stat().st_uid != os.getuid():
                continue
            os.kill(int(m.group(1)), 0)  # still running: not stale
        except ProcessLookupError:
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
        except (OSError, OverflowError):
            continue
    return removed


def _zip_entries(data: bytes) -> int | None:
    """The entry count a zip's end-of-central-directory record declares (None: no record)."""
    end = data.rfind(b"PK\x05\x06", max(0, len(data) - 65557))
    if end < 0 or len(data) < end + 22:
        return None
    return int.from_bytes(data[end + 10 : end + 12], "little")


def _where(where: dict) -> str:
    """diagnosis.json's ``where`` as a line: "valve_flow, joint 1, 19.5-102 Hz, throughout the runs",
    or its note ("no notable departure ...") when the gap is too small to place."""
    if where.get("note") or where.get("subsystem") is None:
        note = where.get("note") or "nowhere beyond the sensor noise"
        return note[:1].upper() + note[1:]
    joints = where.get("joints") or []
    band = where.get("band_hz")
    parts = [
        str(where.get("subsystem", "-")),
        (f"joint{'s' if len(joints) > 1 else ''} {', '.join(map(str, joints))}" if joints else "no joint"),
        (f"{band[0]:.3g}-{band[1]:.3g} Hz" if isinstance(band, (list, tuple)) and len(band) == 2 else "no band"),
    ]
    return ", ".join(parts + ([where["condition"]] if where.get("condition") else []))


def compared_against(nominal: dict) -> str:
    """diagnosis.json's ``nominal`` entry in words: the baseline model and its known effects."""
    known = ", ".join(k.get("spec", k.get("effect", "?")) for k in nominal.get("known", [])) or "none"
    return f"{nominal.get('model', 'the nominal model')}; known effects: {known}"


class DiagnosePanel:
    """Built inside a tab of a :class:`~lab.dashboard.app.SessionView`.

    The session's folder holds ``runs/`` (what the student uploaded or added, within the
    limits above) and ``out/`` (the last diagnosis); :meth:`close` cancels a diagnosis under
    way and removes the folder.
    """

    def __init__(self, view) -> None:
        self.view = view
        gui = view.client.gui
        self.folder = Path(tempfile.mkdtemp(prefix=FOLDER_PREFIX))
        self.runs_dir = self.folder / "runs"
        self.runs_dir.mkdir()
        self.busy = False
        self.closed = False
        self._files_lock = threading.Lock()
        gui.add_markdown(
            "Upload runs in LOG_FORMAT.md (each CSV with its JSON sidecar, or a zip as *Record* downloads), "
            f"or use this session's recording; then **Diagnose**. Limits: {MAX_UPLOAD_BYTES / 1e6:.0f} MB an upload, "
            f"{MAX_RUNS} runs, {MAX_SESSION_BYTES / 1e6:.0f} MB in all."
        )
        self.upload = gui.add_upload_button("Upload a run (CSV, JSON or zip)", mime_type="*/*")
        self.upload.on_upload(lambda _: self._on_upload())
        guard_uploads(view.client, self._refuse)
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
        return sorted(self.runs_dir.glob("*.csv"))

    def _show_files(self) -> None:
        runs = self.runs()
        self.files.content = ("**Runs:** " + ", ".join(p.name for p in runs)) if runs else "*No runs yet.*"

    def _refuse(self, why: str) -> None:
        self.view.client.add_notification("File refused", why, color="red", auto_close_seconds=8.0)

    def _not_diagnosed(self, why: str, a_file: bool) -> None:
        """A diagnosis that stopped: why, in the panel and notified, naming files as the student
        named them (not by the server's folder); ``a_file``: one of the runs was refused."""
        why = why.replace(f"{self.runs_dir}{os.sep}", "").replace(f"{self.folder}{os.sep}", "").rstrip(".")
        advice = " Clear the runs and add them again without that file." if a_file else ""
        self.progress.content = ""
        self.result.content = f"**Not diagnosed:** {html.escape(why)}.{advice}"
        self.view.client.add_notification("Not diagnosed", why, color="red", auto_close_seconds=8.0)

    def add_file(self, name: str, content: bytes) -> None:
        """Keep one uploaded file (a CSV, a JSON sidecar, or a zip of them); a refusal is notified
        once and keeps nothing of that upload."""
        try:
            with self._files_lock:
                if Path(name).suffix.lower() == ".zip":
                    self._add_zip(self._checked_name(name, (".zip",)), content)
                else:
                    self._add_files([self._checked_name(name)], [content])
        except Refused as e:
            self._refuse(str(e))
        self._show_files()

    @staticmethod
    def _checked_name(name: str, suffixes: tuple[str, ...] = (".csv", ".json")) -> str:
        """The file name to keep (its suffix in lower case), or Refused."""
        name = Path(name).name
        if not _NAME.match(name):
            raise Refused(f"{name[:40]!r}: use letters, digits, '_', '-', '.' in file names (at most 120)")
        stem, suffix = Path(name).stem, Path(name).suffix.lower()
        if suffix not in suffixes:
            raise Refused(f"{name}: expected a .csv run, its .json sidecar, or a .zip of them")
        return stem + suffix

    def _room(self, names: list[str], sizes: list[int]) -> None:
        """Refused unless the runs folder can take these files (replacing ones of the same name)."""
        on_disk = {p.name: p.stat().st_size for p in self.runs_dir.iterdir()}
        after = {**on_disk, **dict(zip(names, sizes))}
        if len(after) > MAX_SESSION_FILES:
            raise Refused(f"at most {MAX_SESSION_FILES} files ({MAX_RUNS} runs) at once; clear some first")
        if sum(1 for n in after if n.endswith(".csv")) > MAX_RUNS:
            raise Refused(f"at most {MAX_RUNS} runs at once; clear some first")
        if sum(after.values()) > MAX_SESSION_BYTES:
            raise Refused(f"the runs would take more than {MAX_SESSION_BYTES / 1e6:.0f} MB; clear some first")

    def _add_files(self, names: list[str], contents: list[bytes]) -> None:
        for name, content in zip(names, contents):
            if len(content) > MAX_UPLOAD_BYTES:
                raise Refused(f"{name}: {len(content) / 1e6:.1f} MB is over the {MAX_UPLOAD_BYTES / 1e6:.0f} MB limit")
        self._room(names, [len(c) for c in contents])
        for name, content in zip(names, contents):
            temp = self.runs_dir / f".{name}.part"
            temp.write_bytes(content)
            os.replace(temp, self.runs_dir / name)

    def _add_zip(self, name: str, content: bytes) -> None:
        """Unpack a zip's CSV and JSON entries as a stream, stopping at the caps; all or nothing."""
        if len(content) > MAX_UPLOAD_BYTES:
            raise Refused(f"{name}: {len(content) / 1e6:.1f} MB is over the {MAX_UPLOAD_BYTES / 1e6:.0f} MB limit")
        entries = _zip_entries(content)
        if entries is None:
            raise Refused(f"{name}: not a zip file")
        if entries > MAX_ZIP_ENTRIES:
            raise Refused(f"{name}: {entries} entries, at most {MAX_ZIP_ENTRIES} ({MAX_RUNS} runs with their sidecars)")
        room = min(MAX_ZIP_BYTES, MAX_SESSION_BYTES - sum(p.stat().st_size for p in self.runs_dir.iterdir()))
        staging = Path(tempfile.mkdtemp(prefix=".unzip-", dir=self.folder))
        try:
            names, total = [], 0
            with zipfile.ZipFile(io.BytesIO(content)) as z:
                for m in z.infolist():
                    if m.is_dir() or Path(m.filename).suffix.lower() not in (".csv", ".json"):
                        continue
                    kept = self._checked_name(m.filename)
                    size = 0
                    with z.open(m) as src, open(staging / kept, "wb") as dst:
                        while chunk := src.read(_CHUNK):
                            size += len(chunk)
                            total += len(chunk)
                            if size > MAX_UPLOAD_BYTES:
                                raise Refused(f"{name}: {kept} unpacks to more than {MAX_UPLOAD_BYTES / 1e6:.0f} MB")
                            if total > room:
                                raise Refused(f"{name}: unpacks to more than the {room / 1e6:.0f} MB this session has room for")
                            dst.write(chunk)
                    if kept not in names:
                        names.append(kept)
            self._room(names, [(staging / n).stat().st_size for n in names])
            for n in names:
                os.replace(staging / n, self.runs_dir / n)
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError, ValueError) as e:
            raise Refused(f"{name}: not a readable zip ({str(e)[:80]})") from None
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def _on_upload(self) -> None:
        f = self.upload.value
        self.add_file(f.name, f.content)

    def add_recording(self) -> None:
        """Add the session's recording as runs ``session<n>_<channel>`` (n = 1, 2, ... a recording,
        whatever its number of channels), within the same limits."""
        try:
            data = self.view.recording_zip()
        except ValueError as e:
            return self._refuse(str(e))
        try:
            with self._files_lock, zipfile.ZipFile(io.BytesIO(data)) as z:
                taken = [re.match(r"session(\d+)_", p.name) for p in self.runs()]
                n = 1 + max((int(m.group(1)) for m in taken if m), default=0)
                members = z.infolist()
                self._add_files(
                    [f"session{n}_{Path(m.filename).stem}{Path(m.filename).suffix}" for m in members],
                    [z.read(m) for m in members],  # written by the engine: its sizes are true
                )
        except Refused as e:
            self._refuse(str(e))
        self._show_files()

    def clear(self) -> None:
        if self.busy:
            return self._refuse("a diagnosis is running; clear the runs when it is done")
        with self._files_lock:
            shutil.rmtree(self.runs_dir, ignore_errors=True)
            shutil.rmtree(self.folder / "out", ignore_errors=True)
            self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._show_files()
        self.result.content = self.progress.content = ""

    # --- diagnosis ----------------------------------------------------------------------------

    def start(self) -> None:
        runs = self.runs()
        if self.busy or self.closed:
            return
        if not runs:
            return self._refuse("upload a run first (or add this session's recording)")
        self.busy = True
        self.go.disabled = True
        threading.Thread(target=self._work, args=(runs,), name="lab-diagnose", daemon=True).start()

    def _say(self, msg: str) -> None:
        """The diagnosis's progress; where a closed session's diagnosis stops."""
        if self.closed:
            raise _Cancelled
        self.progress.content = f"*{msg}*"

    def _wait_for_a_slot(self) -> None:
        """Take one of this process's DIAGNOSES_AT_ONCE slots, saying meanwhile how many sessions wait
        (this one included; a free slot goes to whichever asks first); a session closed while it
        waits leaves the queue (_Cancelled)."""
        global _queued
        with _QUEUE_LOCK:
            _queued += 1
        try:
            while not _SLOTS.acquire(timeout=0.5):
                self._say(
                    f"waiting for a free slot: other sessions' diagnoses are running ({_queued} waiting, "
                    f"{DIAGNOSES_AT_ONCE} at a time on this server)"
                )
        finally:
            with _QUEUE_LOCK:
                _queued -= 1

    def _work(self, runs: list[Path]) -> None:
        from lab.diagnosis.core import diagnose

        out = self.folder / "out"
        try:
            self._wait_for_a_slot()
            try:
                # against the plant the student knows, not the paper's ideal
                result = diagnose(runs, out_dir=out, progress=self._say, known=self.view.known_effects())
            finally:
                _SLOTS.release()
            if self.closed:
                raise _Cancelled
        except _Cancelled:
            pass
        except (LabError, ValueError) as e:
            self._not_diagnosed(str(e).splitlines()[0], a_file=isinstance(e, LogFormatError))
        except Exception as e:  # the server carries on whatever a diagnosis does
            self._not_diagnosed(f"the diagnosis failed: {e}", a_file=False)
        else:
            self.progress.content = "*done*"
            self.view.engine.last_diagnosis = result  # what a lesson's objective reads
            self.show(result, out)
        finally:
            self.busy = False
            self.go.disabled = False
            if self.closed:  # closed meanwhile: what the diagnosis wrote goes too
                shutil.rmtree(self.folder, ignore_errors=True)

    def show(self, result: dict, out: Path) -> None:
        """The verdict, the baseline it is against, the candidates' table and the key plots with
        their full captions, all in this tab (full width); the report downloads too."""
        v = result["verdict"]
        where = result.get("where", {})
        nominal = result.get("nominal") or {}
        joints = ", ".join(map(str, v["joints"])) or "-"
        self.result.content = (
            f"### Verdict: **{v['effect']}** (joints {joints}, shrink {v.get('shrink', 0.0):.2f})\n\n"
            + (f"**Compared against:** {compared_against(nominal)}.\n\n" if nominal else "")
            + f"**Where:** {_where(where)}\n\n**Gap** ({result['gap']['metric']}): {result['gap']['total']:.3f} · "
            f"validation: {result['validation']}"
            + "".join(
                f"\n\n**Your runs could not show {html.escape(str(e['effect']))}:** {html.escape(str(e.get('reason', '')))}"
                for e in v.get("not_exercised", [])
            )
            + "".join(
                f"\n\n**Too small to matter: {html.escape(str(e['effect']))}** (joints "
                f"{', '.join(map(str, e.get('joints') or [])) or '-'}): {html.escape(str(e.get('reason', '')))}"
                for e in v.get("too_small", [])
            )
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
        """A hidden effect drawn at random: among the open lesson's ``mystery_effects`` (those its
        recordings can show), else among them all."""
        les = self.view.lesson.lesson
        effects = (les.mystery_effects if les else ()) or mystery_effects()
        self.view.set(mystery_seed=seed_among(random.SystemRandom().randrange(2**30), effects))
        self.mystery_text.content = "*A hidden effect is in your plants now. Record, diagnose, then reveal.*"

    def reveal(self) -> None:
        seed = self.view.engine.settings.mystery_seed
        self.mystery_text.content = "*No mystery plant running.*" if seed < 0 else f"**{draw_mystery(seed).reveal()}**"

    def close(self) -> None:
        """The session ended: cancel a diagnosis under way (at its next step) and remove the folder."""
        self.closed = True
        shutil.rmtree(self.folder, ignore_errors=True)

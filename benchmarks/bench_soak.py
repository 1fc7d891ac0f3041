"""Soak under attack: N sessions on one ``server.py`` while one more client uploads hostile files in a loop.

Starts ``python server.py --max-sessions N+2`` (its own temp directory) and connects N headless
pages (``bench_dashboard.PageClient``: they read and decode every frame as the browser does,
and measure their session's simulated over wall time). Then one more client, a page too,
sends through viser's upload protocol, again and again, the attacks of issue 13:

- a ~120 kB zip that declares 1000 bytes and inflates to 120 MB (a zip bomb lying about its size);
- a zip of 10 000 tiny files;
- an upload declaring 1.5 GB, then its first parts;
- an upload whose parts add up to 12 times what it declared;
- a real run pair, as a zip, until the session's quota refuses more.

Printed: the server's RSS (``/proc/PID/status`` VmRSS) at the start of the window (after
``--warmup``, when every record buffer is full) and at its end, the growth, the largest RSS,
how many uploads were refused, and every other session's sim/wall ratio over the window with
the worst 5 s window of any of them. Targets (issue 13): RSS growth < 50 MB over a 10-minute
soak, every other session >= 0.98x real time. At exit the server gets SIGTERM and its temp
directory must be empty (its session folders removed).

    python benchmarks/bench_soak.py                      # 10 sessions, 10 minutes (600 s)
    python benchmarks/bench_soak.py --no-attack          # the same, the extra client a plain page: the baseline
    python benchmarks/bench_soak.py --sessions 3 --seconds 30 --warmup 25 --json out.json   # what the tests run
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import shutil
import signal
import struct
import sys
import tempfile
import time
import uuid
import zipfile
import zlib
from pathlib import Path

import msgspec
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_dashboard import (  # noqa: E402
    REPO,
    WINDOW_S,
    PageClient,
    free_port,
    rss_mb,
    server_process,
)

RSS_GROWTH_TARGET_MB = 50.0
RATIO_TARGET = 0.98


# --- the attacks ---------------------------------------------------------------------------------


def zipped(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def lying_zip(real_bytes: int, declared: int = 1000) -> bytes:
    """A zip with one ``run.csv`` that declares ``declared`` bytes and inflates to ``real_bytes``."""
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    chunk = b"0" * (1 << 20)
    body = b"".join(comp.compress(chunk) for _ in range(real_bytes >> 20)) + comp.flush()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("run.csv", b"t")  # a placeholder entry, patched below
    data = bytearray(buf.getvalue())
    local = data.index(b"PK\x03\x04")
    name_len, extra_len = (int.from_bytes(data[local + k : local + k + 2], "little") for k in (26, 28))
    start = local + 30 + name_len + extra_len
    old_comp = int.from_bytes(data[local + 18 : local + 22], "little")
    data[start : start + old_comp] = body
    for header, size_at in ((local, 18), (data.index(b"PK\x01\x02"), 20)):
        data[header + size_at : header + size_at + 4] = len(body).to_bytes(4, "little")  # compressed: true
        data[header + size_at + 4 : header + size_at + 8] = declared.to_bytes(4, "little")  # uncompressed: a lie
    central = data.index(b"PK\x01\x02")
    end = data.index(b"PK\x05\x06")
    data[end + 16 : end + 20] = central.to_bytes(4, "little")  # the directory moved with the body
    return bytes(data)


def upload_messages(button: str, name: str, data: bytes, part_bytes: int = 1 << 20, size_bytes=None, part_count=None):
    """The messages a page sends for one file picked in an upload button."""
    tid = uuid.uuid4().hex
    n_parts = -(-len(data) // part_bytes)
    yield {
        "type": "FileTransferStartUpload",
        "source_component_uuid": button,
        "transfer_uuid": tid,
        "filename": name,
        "mime_type": "application/octet-stream",
        "part_count": n_parts if part_count is None else part_count,
        "size_bytes": len(data) if size_bytes is None else size_bytes,
    }
    for k in range(n_parts):
        yield {
            "type": "FileTransferPart",
            "source_component_uuid": button,
            "transfer_uuid": tid,
            "part_index": k,
            "content": data[k * part_bytes : (k + 1) * part_bytes],
        }


def attacks(run_zip: bytes) -> list[tuple[str, dict]]:
    """(file name, upload_messages keywords) of one round of attacks."""
    return [
        ("bomb.zip", {"data": lying_zip(120 << 20)}),
        ("many.zip", {"data": zipped({f"s{k}.json": b"{}" for k in range(10_000)})}),
        ("huge.zip", {"data": b"\0" * (4 << 20), "size_bytes": 1_500_000_000, "part_count": 1500}),
        ("liar.csv", {"data": b"1" * (12 << 20), "part_bytes": 4 << 20, "size_bytes": 1 << 20, "part_count": 3}),
        ("runs.zip", {"data": run_zip}),
    ]


def recording_zip() -> bytes:
    from lab.dashboard.engine import Engine

    e = Engine()
    e.advance(2000)
    return e.recording_zip()


class Attacker(PageClient):
    """A page that, once its session runs, uploads the attacks in a loop (and counts the refusals)."""

    button: str | None = None
    refused: int = 0
    rounds: int = 0

    def handle_frame(self, raw: bytes, now: float) -> bytes | None:
        size, csize = struct.unpack_from("<QQ", raw, 0)
        for m in msgspec.msgpack.decode(self._zstd.decompress(raw[16 : 16 + csize], max_output_size=size))["messages"]:
            kind = m.get("type")
            if kind == "GuiUploadButtonMessage" and self.button is None:
                self.button = m["uuid"]
            elif kind == "NotificationShowMessage" and m["props"].get("title") == "File refused":
                self.refused += 1
        return super().handle_frame(raw, now)

    async def attack(self, stop: asyncio.Event, payloads: list[tuple[str, dict]], pause_s: float) -> None:
        while not stop.is_set() and (self.ws is None or self.button is None):
            await asyncio.sleep(0.1)
        while not stop.is_set():
            for name, kw in payloads:
                for m in upload_messages(self.button, name, **kw):
                    await self.ws.send(msgspec.msgpack.encode(m))
                await asyncio.sleep(pause_s)
                if stop.is_set():
                    return
            self.rounds += 1


async def drive(args, port: int, pid: int) -> dict:
    stop = asyncio.Event()
    url = f"ws://127.0.0.1:{port}"
    pages = [PageClient(i, url, "torque_sine") for i in range(args.sessions)]
    tasks = []
    for c in pages:
        tasks.append(asyncio.create_task(c.run(stop)))
        t_end = time.perf_counter() + 60.0
        while not (c.started or c.full or c.closed) and time.perf_counter() < t_end:
            await asyncio.sleep(0.05)
    attacker = Attacker(args.sessions, url, "torque_sine")
    tasks.append(asyncio.create_task(attacker.run(stop)))
    if not args.no_attack:
        tasks.append(asyncio.create_task(attacker.attack(stop, attacks(recording_zip()), args.pause)))
    await asyncio.sleep(args.warmup)
    samples = []  # (wall, RSS MB)
    w0 = time.perf_counter()
    while True:
        samples.append((time.perf_counter(), rss_mb(pid)))
        if samples[-1][0] >= w0 + args.seconds:
            break
        await asyncio.sleep(min(args.sample, max(0.0, w0 + args.seconds - time.perf_counter())))
    w1 = samples[-1][0]
    stop.set()
    for c in [*pages, attacker]:
        if c.ws is not None:
            try:
                await c.ws.close()
            except Exception:
                pass
    await asyncio.gather(*tasks, return_exceptions=True)
    ratios = [c.ratio(w0, w1) for c in pages]
    windows = []
    for c in pages:
        k = w0
        while k + WINDOW_S <= w1 + 1e-9:
            r = c.ratio(k, k + WINDOW_S)
            if r is not None:
                windows.append(r)
            k += WINDOW_S
    rss = np.array([r for _, r in samples])
    return {
        "sessions": args.sessions,
        "seconds": w1 - w0,
        "rss_start_mb": float(rss[0]),
        "rss_end_mb": float(rss[-1]),
        "rss_growth_mb": float(rss[-1] - rss[0]),
        "rss_max_mb": float(rss.max()),
        "ratios": ratios,
        "ratio_min": min((r for r in ratios if r is not None), default=None),
        "ratio_worst_5s": min(windows, default=None),
        "attack_rounds": attacker.rounds,
        "uploads_refused": attacker.refused,
        "errors": [c.error for c in [*pages, attacker] if c.error],
        "full": sum(c.full for c in pages),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=10, help="sessions besides the attacker's (default 10)")
    ap.add_argument("--seconds", type=float, default=600.0, help="the measured window [s] (default 600)")
    ap.add_argument("--warmup", type=float, default=30.0, help="before the window: every 20 s record buffer full [s]")
    ap.add_argument("--sample", type=float, default=2.0, help="RSS sampling period [s]")
    ap.add_argument("--pause", type=float, default=0.5, help="between two attacks [s]")
    ap.add_argument("--no-attack", action="store_true", help="the same clients, the extra one a plain page: the baseline")
    ap.add_argument("--json", default=None, help="also write the results to this file")
    args = ap.parse_args(argv)
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    log = tmp / "server.log"
    env = {**os.environ, "TMPDIR": str(tmp / "server-tmp")}
    (tmp / "server-tmp").mkdir()
    cmd = [sys.executable, "server.py", "--port", str(port), "--max-sessions", str(args.sessions + 2)]
    with server_process(cmd, str(log), REPO, env=env, stop=signal.SIGTERM, stop_wait_s=30.0) as proc:
        result = asyncio.run(drive(args, port, proc.pid))
    text = log.read_text()
    result["server_exit"] = proc.returncode
    result["server_tracebacks"] = text.count("Traceback")
    result["longest_log_line"] = max((len(line) for line in text.splitlines()), default=0)
    result["left_in_temp"] = sorted(p.name for p in (tmp / "server-tmp").iterdir())
    shutil.rmtree(tmp, ignore_errors=True)
    ok_rss = result["rss_growth_mb"] < RSS_GROWTH_TARGET_MB
    ok_rt = result["ratio_min"] is not None and result["ratio_min"] >= RATIO_TARGET
    extra = "plain page" if args.no_attack else "attacker"
    print(f"bench_soak: {result['sessions']} sessions + 1 {extra}, {result['seconds']:.0f} s window ({os.cpu_count()} cores)")
    print(
        f"  server RSS start {result['rss_start_mb']:.0f} MB, end {result['rss_end_mb']:.0f} MB, "
        f"growth {result['rss_growth_mb']:+.1f} MB (target < {RSS_GROWTH_TARGET_MB:.0f}: {'yes' if ok_rss else 'NO'}), "
        f"max {result['rss_max_mb']:.0f} MB"
    )
    ratios = ", ".join("-" if r is None else f"{r:.3f}" for r in result["ratios"])
    worst = result["ratio_worst_5s"]
    print(
        f"  sim/wall of the other sessions: {ratios}; min {result['ratio_min'] or float('nan'):.3f} "
        f"(target >= {RATIO_TARGET}: {'yes' if ok_rt else 'NO'}), worst 5 s window {worst or float('nan'):.3f}"
    )
    print(
        f"  attacks: {result['attack_rounds']} rounds, {result['uploads_refused']} uploads refused; server tracebacks "
        f"{result['server_tracebacks']}, longest log line {result['longest_log_line']} chars, exit {result['server_exit']}, "
        f"left in its temp dir: {result['left_in_temp'] or 'nothing'}"
    )
    if result["errors"]:
        print(f"  client errors: {result['errors']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

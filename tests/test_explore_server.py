"""Explorer server: decoding matches the model, bad requests get 4xx and the server survives
a burst of them, loopback-only binding, export refused outside the (validated) box."""

from __future__ import annotations

import csv
import http.client
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import wavy

from demospace.api import train
from demospace.explore import Explorer, ExplorerError, make_server, start_in_thread
from demospace.library import Library, SafetyLimits
from demospace.trained import load_model

pytest.importorskip("plotly")

SMALL = {"g_hidden": [32, 32], "t_hidden": [16], "m": 8, "k": 10, "enc_channels": [8, 8, 8, 8],
         "temporal_channels": [8, 8, 8, 8, 8, 8]}


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("explore_model")
    np.savez(root / "wavy.npz", train=wavy().values)
    return train({"data": {"source": str(root / "wavy.npz"), "val_fraction": 0.25},
                  "model": {"family": "timewarp_vae", "latent_dim": 2, **SMALL},
                  "train": {"steps": 10, "batch_size": 8, "lr": 1e-3, "progress": False, "tensorboard": False},
                  "out": str(root / "tw")})


@pytest.fixture(scope="module")
def server(model: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    srv = make_server(Explorer(model, export_dir=tmp_path_factory.mktemp("exports")), port=0)
    start_in_thread(srv)
    yield srv
    srv.shutdown()
    srv.server_close()


def request(srv, method: str, path: str, body: bytes | str | None = None,
            headers: dict[str, str] | None = None) -> tuple[int, dict]:
    host, port = srv.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=10)
    try:
        hdrs = {"Content-Type": "application/json", **(headers or {})}
        conn.request(method, path, body=body.encode() if isinstance(body, str) else body, headers=hdrs)
        res = conn.getresponse()
        raw = res.read()
        ctype = res.getheader("Content-Type", "")
        return res.status, json.loads(raw) if "json" in ctype and raw else {"raw": raw}
    finally:
        conn.close()


def post(srv, path: str, obj) -> tuple[int, dict]:
    return request(srv, "POST", path, json.dumps(obj))


def test_info_page_and_assets_are_served_locally(server) -> None:
    status, info = request(server, "GET", "/api/info")
    assert status == 200 and info["latent_dim"] == 2 and info["kind"] == "path2d" and info["has_timing"]
    assert len(info["demos"]["latents"]) == 18 and not info["validated"]
    status, page = request(server, "GET", "/")
    html = page["raw"].decode()
    assert status == 200 and "/static/plotly.min.js" in html and "http" not in html.replace("http-equiv", "")
    for name in ("plotly.min.js", "explorer.js", "explorer.css"):
        status, body = request(server, "GET", f"/static/{name}")
        assert status == 200 and len(body["raw"]) > 1000


def test_decode_matches_the_trained_model(server, model: Path) -> None:
    trained = load_model(model)
    _, info = request(server, "GET", "/api/info")
    z = np.asarray(info["box"]["lower"]) * 0.3 + np.asarray(info["box"]["upper"]) * 0.7
    status, res = post(server, "/api/decode", {"z": z.tolist()})
    assert status == 200
    np.testing.assert_allclose(res["trajectory"], trained.decode(z[None])[0], atol=1e-8)
    assert res["inside_box"] and len(res["speed"]) == trained.n_steps - 1
    assert res["nearest"]["label"] and len(res["timing"]["real_time"]) == trained.n_steps
    assert np.all(np.diff(res["timing"]["real_time"]) >= 0)


BAD = [
    ("POST", "/api/decode", "{not json", 400),
    ("POST", "/api/decode", '{"z": [NaN, 0]}', 400),
    ("POST", "/api/decode", '{"z": [Infinity, 0]}', 400),
    ("POST", "/api/decode", '{"z": [0.1]}', 400),
    ("POST", "/api/decode", '{"z": [0.1, 0.2, 0.3]}', 400),
    ("POST", "/api/decode", '{"z": ["a", 0]}', 400),
    ("POST", "/api/decode", '{"z": [true, 0]}', 400),
    ("POST", "/api/decode", '{"z": 3}', 400),
    ("POST", "/api/decode", "[1, 2]", 400),
    ("POST", "/api/decode", '{"w": [0, 0]}', 400),
    ("POST", "/api/decode", '{"z": [1e300, 0]}', 422),
    ("POST", "/api/decode", "\xff\xfe", 400),
    ("POST", "/api/export", '{"z": [0, 0], "formats": ["exe"]}', 400),
    ("POST", "/api/export", '{"z": [0, 0], "formats": [["csv"]]}', 400),
    ("POST", "/api/decode", '{"z": [1' + "0" * 400 + ", 0]}", 400),  # an int beyond a float's range
    ("POST", "/api/decode", '{"z": [1' + "0" * 5000 + ", 0]}", 400),  # beyond int()'s 4,300 digits
    ("POST", "/api/nothing", "{}", 404),
    ("GET", "/etc/passwd", None, 404),
    ("GET", "/static/../../secret", None, 404),
    ("GET", "/api/decode", None, 404),
    ("DELETE", "/api/info", None, 405),
    ("PUT", "/api/decode", "{}", 405),
]


@pytest.mark.parametrize(("method", "path", "body", "code"), BAD)
def test_bad_requests_get_4xx_with_a_message(server, method: str, path: str, body: str | None, code: int) -> None:
    status, res = request(server, method, path, body)
    assert status == code and res["error"]


def test_wrong_headers_and_oversized_bodies(server) -> None:
    assert request(server, "POST", "/api/decode", '{"z": [0, 0]}', {"Content-Type": "text/plain"})[0] == 415
    assert request(server, "POST", "/api/decode", '{"z": [0, 0]}', {"Origin": "http://evil.example"})[0] == 403
    assert request(server, "POST", "/api/decode", "x" * 70_000)[0] == 413
    host, port = server.server_address[:2]
    for raw in (b"GARBAGE\r\n\r\n", b"GET / HTTP/9.9\r\n\r\n", b"FOO /api/info HTTP/1.1\r\nHost: x\r\n\r\n",
                b"POST /api/decode HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n\r\n",
                b"POST /api/decode HTTP/1.1\r\nContent-Type: application/json\r\nContent-Length: zz\r\n\r\n",
                b"POST /api/decode HTTP/1.1\r\nContent-Type: application/json\r\nContent-Length: \xb2\r\n\r\n",
                b"POST /api/decode HTTP/1.1\r\nContent-Type: application/json\r\nContent-Length: " + b"9" * 5000
                + b"\r\n\r\n"):
        with socket.create_connection((host, port), timeout=5) as s:
            s.sendall(raw)
            head = s.recv(200).decode("latin-1")
        assert head.split()[1].startswith("4"), (raw, head)


def test_a_body_cut_short_by_the_end_of_the_connection_gets_no_answer(server) -> None:
    """End of file inside the body means the client hung up or the server is closing (server_close ends
    the reading side of open connections): there is no one to answer, and a 400 would blame the client
    for the shutdown (a hammered explorer answered one when stopped by Ctrl-C)."""
    host, port = server.server_address[:2]
    with socket.create_connection((host, port), timeout=5) as s:
        s.sendall(b"POST /api/decode HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 40\r\n\r\n{\"z\": [0,")
        s.shutdown(socket.SHUT_WR)
        assert s.recv(200) == b""  # closed without a reply
    assert request(server, "GET", "/api/info")[0] == 200  # and the server carries on


def test_survives_a_burst_of_malformed_requests(server) -> None:
    host, port = server.server_address[:2]
    errors: list[object] = []

    def attack(k: int) -> None:
        try:
            for i in range(10):
                kind = (k + i) % 4
                if kind == 0:
                    status, _ = request(server, "POST", "/api/decode", '{"z": [NaN]}')
                elif kind == 1:
                    status, _ = request(server, "POST", "/api/decode", "{" * 5000)
                elif kind == 2:
                    status, _ = request(server, "GET", f"/{'x' * 300}")
                else:  # half a request, then hang up
                    with socket.create_connection((host, port), timeout=5) as s:
                        s.sendall(b"POST /api/decode HTTP/1.1\r\nContent-Length: 100\r\n")
                    continue
                if not 400 <= status < 500:
                    errors.append(status)
        except Exception as exc:  # noqa: BLE001 - collected and reported below
            errors.append(exc)

    threads = [threading.Thread(target=attack, args=(k,)) for k in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert errors == []
    _, info = request(server, "GET", "/api/info")
    status, res = post(server, "/api/decode", {"z": info["centre"]})
    assert status == 200 and len(res["trajectory"]) == 200


def test_refuses_non_loopback_addresses_unless_told(model: Path, tmp_path: Path) -> None:
    ex = Explorer(model, export_dir=tmp_path, demos=False)
    for host in ("0.0.0.0", "192.168.1.20", "example.com", "::"):
        with pytest.raises(ExplorerError, match="not a loopback address"):
            make_server(ex, host=host, port=0)
    with pytest.raises(ExplorerError, match="port"):
        make_server(ex, port=70000)
    srv = make_server(ex, host="0.0.0.0", port=0, allow_remote=True)
    try:
        assert srv.server_address[0] == "0.0.0.0"
    finally:
        srv.server_close()
    srv = make_server(ex, host="127.0.0.1", port=0)
    busy = srv.server_address[1]
    try:
        with pytest.raises(ExplorerError, match="cannot listen"):
            make_server(ex, host="127.0.0.1", port=busy)
    finally:
        srv.server_close()


def test_export_writes_csv_and_json_and_refuses_outside_the_box(server, model: Path) -> None:
    trained = load_model(model)
    _, info = request(server, "GET", "/api/info")
    z = info["centre"]
    status, res = post(server, "/api/export", {"z": z})
    assert status == 200 and set(res["files"]) == {"csv", "json"}
    doc = json.loads(Path(res["files"]["json"]).read_text())
    np.testing.assert_allclose(doc["trajectory"], trained.decode(np.asarray(z)[None])[0], atol=1e-9)
    assert doc["latent"] == pytest.approx(z) and doc["model_id"] == str(model) and doc["validated"] is False
    rows = list(csv.DictReader(Path(res["files"]["csv"]).open()))
    assert len(rows) == 200 and float(rows[-1]["y"]) == pytest.approx(doc["trajectory"][-1][1])
    outside = [info["box"]["upper"][0] + 1e-3, z[1]]
    status, res = post(server, "/api/export", {"z": outside})
    assert status == 403 and "outside" in res["error"] and "z1=" in res["error"]


def test_dns_rebinding_host_and_origin_are_refused(server) -> None:
    port = server.server_address[1]
    exports = set(server.explorer.export_dir.glob("*"))
    rebinding = {"Host": f"attacker.example:{port}", "Origin": f"http://attacker.example:{port}"}
    status, res = request(server, "POST", "/api/export", json.dumps({"z": [0.0, 0.0]}), rebinding)
    assert status == 403 and "attacker.example" in res["error"]
    assert set(server.explorer.export_dir.glob("*")) == exports  # nothing was written
    for path in ("/", "/api/info"):
        assert request(server, "GET", path, headers={"Host": f"attacker.example:{port}"})[0] == 403
    assert request(server, "GET", "/api/info", headers={"Host": f"localhost:{port}",
                                                        "Origin": f"http://evil.example:{port}"})[0] == 403
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "127.0.0.1", f"LOCALHOST.:{port}"):
        assert request(server, "GET", "/api/info", headers={"Host": host})[0] == 200, host
    assert request(server, "POST", "/api/decode", '{"z": [0, 0]}',
                   {"Host": f"localhost:{port}", "Origin": f"http://localhost:{port}"})[0] == 200


def test_host_check_accepts_loopback_and_the_bind_address_only() -> None:
    from demospace.explore.server import host_allowed

    assert host_allowed("127.0.0.1:8765", "127.0.0.1") and host_allowed("[::1]:80", "127.0.0.1")
    assert host_allowed("192.168.1.5:8765", "192.168.1.5") and host_allowed("192.168.1.5", "0.0.0.0")
    assert not host_allowed("192.168.1.6:8765", "192.168.1.5")
    for foreign in ("attacker.example", "127.0.0.1.attacker.example:80", "", "my-laptop.local"):
        assert not host_allowed(foreign, "0.0.0.0"), foreign


def _wave_entry(model: Path, tmp_path: Path) -> tuple[Library, np.ndarray, np.ndarray]:
    """A library holding `model` as the (not yet validated) entry 'wave'; latents drawn in its candidate
    box and the largest x each one's path reaches."""
    lib = Library(tmp_path / "lib")
    lib.add(model, task="draw a wave", name="wave")
    cand = lib.get("wave").box()
    z = np.random.default_rng(1).uniform(cand.lo, cand.hi, size=(2000, 2))
    return lib, z, load_model(model).decode(z)[:, :, 0].max(axis=1)


def test_export_refused_outside_a_validated_box(model: Path, tmp_path: Path) -> None:
    lib, z, xmax = _wave_entry(model, tmp_path)
    limits = SafetyLimits(workspace={"x": (-10.0, float(np.quantile(xmax, 0.6)))})
    entry, _ = lib.validate("wave", limits, n_samples=10_000)
    box = entry.box()
    ex = Explorer("wave", library=lib, export_dir=tmp_path / "exports")
    assert ex.info()["validated"] and ex.info()["box"] == box.to_dict()
    srv = make_server(ex, port=0)
    start_in_thread(srv)
    try:
        assert post(srv, "/api/export", {"z": box.centre.tolist()})[0] == 200
        removed = z[~box.contains(z)]
        status, res = post(srv, "/api/export", {"z": removed[0].tolist()})
        assert status == 403 and "validated box" in res["error"]
        status, res = post(srv, "/api/decode", {"z": removed[0].tolist()})
        assert status == 200 and not res["inside_box"] and res["safety"]["checked"]
    finally:
        srv.shutdown()
        srv.server_close()
    assert len(list((tmp_path / "exports").glob("*.json"))) == 1


CLI = """
import sys, typer
from demospace.explore.commands import register
app = typer.Typer()
register(app)
@app.command()
def _unused() -> None:
    pass
app(sys.argv[1:])
"""


@pytest.mark.slow
def test_explore_command_prints_the_url_and_refuses_remote_hosts(model: Path, tmp_path: Path) -> None:
    refused = subprocess.run([sys.executable, "-c", CLI, "explore", str(model), "--host", "0.0.0.0"],
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "not a loopback address" in refused.stderr and "--allow-remote" in refused.stderr
    proc = subprocess.Popen([sys.executable, "-c", CLI, "explore", str(model), "--port", "0", "--export-dir",
                             str(tmp_path / "ex")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        url = re.search(r"http://127\.0\.0\.1:\d+/", lines[1])
        assert url, lines
        info = json.loads(urllib.request.urlopen(url.group(0) + "api/info", timeout=10).read())
        assert info["latent_dim"] == 2 and "not validated" in lines[0]
    finally:
        proc.send_signal(signal.SIGINT)
        try:  # generous: a loaded 2-core CI machine once needed more than 20 s
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate(timeout=10)
            raise AssertionError(f"explore did not stop on Ctrl-C; its stderr ends:\n{err[-3000:]}") from None
    assert proc.returncode == 0, proc.stderr.read()[-3000:]


def _hammer(url: str, stop: threading.Event, failures: list[str]) -> None:
    """Decode and export over one keep-alive connection until `stop` (a browser dragging a slider)."""
    host, port = url.split("//")[1].strip("/").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    i = 0
    try:
        conn.request("GET", "/api/info")
        box = json.loads(conn.getresponse().read())["box"]
        lower, upper = np.asarray(box["lower"]), np.asarray(box["upper"])
        while not stop.is_set():
            path = "/api/export" if i % 7 == 3 else "/api/decode"
            z = lower + (upper - lower) * (0.2 + 0.6 * ((i * 0.37) % 1.0))  # inside the validated box
            conn.request("POST", path, json.dumps({"z": z.tolist()}), {"Content-Type": "application/json"})
            status = conn.getresponse()
            status.read()
            if status.status != 200:
                failures.append(f"{path}: {status.status}")
            i += 1
    except (OSError, http.client.HTTPException):
        pass  # the server went away mid-request: expected once it is stopped


@pytest.mark.slow
def test_ctrl_c_during_traffic_exits_cleanly_every_time(model: Path, tmp_path: Path) -> None:
    """Ctrl-C while requests are being decoded: every run exits 0 through the interpreter's normal
    teardown. With daemon request threads, 12 runs of 20 aborted there (exit -6, "terminate called
    without an active exception"); the request threads are now joined first."""
    for run in range(4):
        proc = subprocess.Popen([sys.executable, "-c", CLI, "explore", str(model), "--port", "0", "--export-dir",
                                 str(tmp_path / f"ex{run}")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        stop, failures = threading.Event(), []
        try:
            lines = [proc.stdout.readline(), proc.stdout.readline()]
            url = re.search(r"http://127\.0\.0\.1:\d+/", lines[1])
            assert url, lines
            clients = [threading.Thread(target=_hammer, args=(url.group(0), stop, failures), daemon=True)
                       for _ in range(2)]
            for c in clients:
                c.start()
            deadline = time.monotonic() + 20
            while not list((tmp_path / f"ex{run}").glob("*.json")) and time.monotonic() < deadline:
                time.sleep(0.05)  # requests are flowing: at least one export is on disk
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=60)
        finally:
            stop.set()
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, f"run {run}: exit {proc.returncode}; stderr ends:\n{err[-3000:]}"
        assert not failures, failures[:5]
        assert list((tmp_path / f"ex{run}").glob("*.json"))


# --- an independent review, 2026-12-24: exports whole and never clashing, a box validated anew, Ctrl-C at start ---
def test_two_explorers_exporting_in_the_same_second_keep_both_files(model: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import demospace.explore.core as core

    monkeypatch.setattr(core.time, "strftime", lambda *_: "20260101-000000")  # the same second for both
    a = Explorer(model, export_dir=tmp_path, demos=False)
    b = Explorer(model, export_dir=tmp_path, demos=False)
    za, zb = a.box.centre, a.box.centre + 0.3 * a.box.widths
    fa, fb = a.export(za)["files"], b.export(zb)["files"]
    assert fa["json"] != fb["json"] and fa["csv"] != fb["csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(Path(f).name for f in (*fa.values(), *fb.values()))
    np.testing.assert_allclose(json.loads(Path(fa["json"]).read_text())["latent"], za, atol=1e-9)
    np.testing.assert_allclose(json.loads(Path(fb["json"]).read_text())["latent"], zb, atol=1e-9)


FULL_DISK = """
import resource, signal, sys
from pathlib import Path
import numpy as np
from demospace.explore import Explorer
ex = Explorer(sys.argv[1], export_dir=sys.argv[2], demos=False)
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[3]), resource.RLIM_INFINITY))
try:
    ex.export(ex.box.centre)
except OSError as exc:
    print("refused", exc.errno)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
def test_an_export_that_cannot_be_written_leaves_no_file(model: Path, tmp_path: Path) -> None:
    """A full disk (a file-size limit standing in for it) halfway through an export: neither the JSON nor
    the CSV, nor a temporary file, is left in the export folder."""
    probe = Explorer(model, export_dir=tmp_path / "probe", demos=False)
    doc = probe.export(probe.box.centre)
    limit = len(json.dumps(doc["json"], indent=1)) + 10  # the JSON fits, the CSV does not
    out = subprocess.run([sys.executable, "-c", FULL_DISK, str(model), str(tmp_path / "ex"), str(limit)],
                         capture_output=True, text=True, timeout=120)
    assert "refused" in out.stdout, out.stdout + out.stderr[-2000:]
    assert list((tmp_path / "ex").iterdir()) == []


@contextmanager
def _serving(ex: Explorer) -> Iterator[Any]:
    """The explorer's server on a free port, in a thread, for the block."""
    srv = make_server(ex, port=0)
    start_in_thread(srv)
    try:
        yield srv
    finally:
        srv.shutdown()
        srv.server_close()


def test_a_box_validated_again_while_exploring_is_the_one_enforced(model: Path, tmp_path: Path) -> None:
    lib, z, xmax = _wave_entry(model, tmp_path)
    loose = lib.validate("wave", SafetyLimits(workspace={"x": (-10.0, 10.0)}), n_samples=2000)[0].box()
    ex = Explorer("wave", library=lib, export_dir=tmp_path / "exports", demos=False)
    with _serving(ex) as srv:
        tight = lib.validate("wave", SafetyLimits(workspace={"x": (-10.0, float(np.quantile(xmax, 0.7)))}),
                             n_samples=2000)[0].box()
        removed = z[loose.contains(z) & ~tight.contains(z)][0]
        status, res = post(srv, "/api/export", {"z": removed.tolist()})
        assert status == 403 and "validated box" in res["error"]
        status, info = request(srv, "GET", "/api/info")
        assert status == 200 and info["box"] == tight.to_dict()  # the page gets the new box
        import shutil

        shutil.rmtree(tmp_path / "lib" / "wave" / "validation")  # the report lost: nothing is exported
        status, res = post(srv, "/api/export", {"z": tight.centre.tolist()})
        assert status == 409 and "Restart the explorer" in res["error"]
    assert not (tmp_path / "exports").exists() or list((tmp_path / "exports").iterdir()) == []


def test_an_entry_whose_model_is_replaced_while_exploring_exports_nothing(model: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file, save_file

    lib, _, _ = _wave_entry(model, tmp_path)
    box = lib.validate("wave", SafetyLimits(workspace={"x": (-10.0, 10.0)}), n_samples=2000)[0].box()
    ex = Explorer("wave", library=lib, export_dir=tmp_path / "exports", demos=False)
    with _serving(ex) as srv:
        assert post(srv, "/api/export", {"z": box.centre.tolist()})[0] == 200
        weights = lib.get("wave").model_folder / "weights.safetensors"
        other = {k: v + 0.01 for k, v in load_file(weights).items()}  # another model, same shapes
        save_file(other, tmp_path / "other.safetensors")
        os.replace(tmp_path / "other.safetensors", weights)
        for path in ("/api/export", "/api/decode"):
            status, res = post(srv, path, {"z": box.centre.tolist()})
            assert status == 409 and "was replaced" in res["error"] and "Restart the explorer" in res["error"], res
    assert len(list((tmp_path / "exports").glob("*.json"))) == 1  # only the export before the swap


def test_ctrl_c_while_the_explorer_starts_stops_it_cleanly(model: Path, tmp_path: Path) -> None:
    from demospace.explore.server import serve

    seen: list = []

    def interrupted(server: object) -> None:  # Ctrl-C as the first lines are printed
        seen.append(server)
        raise KeyboardInterrupt

    serve(str(model), port=0, export_dir=tmp_path, on_ready=interrupted)  # returns: no KeyboardInterrupt
    assert seen and seen[0].socket.fileno() == -1  # type: ignore[attr-defined]

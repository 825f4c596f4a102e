"""The annotation web app's HTTP API (§6.6), its inputs, security checks and helper pictures."""

import http.client
import json
import socket
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from posenet_hybrid.annotate import load_posebits, scan_images
from posenet_hybrid.annotate.helpers import MARGIN, PANEL, find_examples
from posenet_hybrid.annotate.server import MAX_BODY, AnnotationApp, AnnotationServer
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ConfigError, FormatError
from posenet_hybrid.posebits.definitions import THESIS_POOL, evaluate, features

ROOT = Path(__file__).resolve().parents[2]
GOOD = ["a.png", "b.png", "my photo é.png", "sub/c.jpg"]


def make_images(folder: Path) -> None:
    (folder / "sub").mkdir(parents=True)
    (folder / ".hidden").mkdir()
    for k, name in enumerate(GOOD):
        img = np.full((40 + k, 30, 3), 50 * k, np.uint8)
        cv2.imwrite(str(folder / name), img)
    cv2.imwrite(str(folder / ".hidden" / "x.png"), np.zeros((5, 5, 3), np.uint8))
    (folder / "broken.jpg").write_bytes(b"definitely not a JPEG")
    png = (folder / "a.png").read_bytes()
    (folder / "truncated.png").write_bytes(png[: len(png) // 2])
    (folder / "notes.txt").write_text("not an image")
    secret = folder.parent / "secret.txt"
    secret.write_text("secret")
    (folder / "link.png").symlink_to(secret)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("annotate") / "images"
    make_images(d)
    return d


@pytest.fixture(scope="module")
def mocap_dir(tmp_path_factory):
    from posenet_hybrid.data.procedural import MOTIONS, procedural_motion
    from posenet_hybrid.posebits.database import MoCapDatabase

    db = MoCapDatabase.from_motions([procedural_motion(k, 2.0, 10.0) for k in MOTIONS])
    return db.save(tmp_path_factory.mktemp("mocap") / "db")


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    made = []

    def make(folder, bits, db, **kw):
        app = AnnotationApp(folder, bits, db, **kw)
        srv = AnnotationServer("127.0.0.1", 0, app)
        srv.start_background()
        made.append(srv)
        return srv

    yield make
    for srv in made:
        srv.shutdown()
        srv.server_close()


@pytest.fixture(scope="module")
def server(servers, folder, tmp_path_factory):
    d = tmp_path_factory.mktemp("db")
    return servers(folder, load_posebits("thesis:12"), d / "labels.sqlite",
                   helpers_dir=d / "helpers", helper_random=200)


def call(srv, method, path, body=None, headers=None, raw=None):
    con = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=60)
    h = dict(headers or {})
    data = raw
    if body is not None:
        data = json.dumps(body).encode()
        h.setdefault("Content-Type", "application/json")
    con.request(method, path, body=data, headers=h)
    r = con.getresponse()
    payload = r.read()
    con.close()
    ctype = r.getheader("Content-Type") or ""
    out = json.loads(payload) if ctype.startswith("application/json") else payload
    return r.status, dict(r.getheaders()), out


# ---------------------------------------------------------------------------- inputs
def test_scan_images_lists_unreadable(folder):
    good, bad = scan_images(folder)
    assert good == sorted(GOOD)
    reasons = dict(bad)
    assert set(reasons) == {"broken.jpg", "truncated.png", "link.png"}
    assert "outside" in reasons["link.png"]
    with pytest.raises(ConfigError):
        scan_images(folder / "nope")


def test_load_posebits(tmp_path):
    assert [p.name for p in load_posebits("thesis")] == [p.name for p in THESIS_POOL]
    assert len(load_posebits("thesis:5")) == 5
    from posenet_hybrid.posebits.definitions import CAMERA_POOL, FULL_POOL

    assert load_posebits("camera") == list(CAMERA_POOL) and load_posebits("full") == list(FULL_POOL)
    names = tmp_path / "names.json"
    names.write_text('["facing_camera", "right_wrist_above_hips"]')
    assert [p.kind for p in load_posebits(names)] == ["camera", "relative"]
    assert len(load_posebits("generated:4:1")) == 4
    f = tmp_path / "set.json"
    f.write_text(json.dumps({"posebits": [
        "torso_upright",
        {"kind": "relative", "joints": ["left_wrist", "neck"], "direction": "above"},
        {"kind": "distance", "joints": ["left_wrist", "right_wrist"], "threshold": 0.1,
         "greater": False, "name": "hands_together", "question": "Are the hands together?"},
    ]}))
    bits = load_posebits(f)
    assert [p.name for p in bits] == ["torso_upright", "left_wrist_above_neck", "hands_together"]
    assert bits[1].question == "Is the left wrist above the neck?"
    assert bits[2].question == "Are the hands together?" and not bits[2].greater
    for bad, match in [
        ("[1]", "posebit 0"), ("{}", "non-empty list"), ("[\"nope\"]", "not a thesis or camera posebit"),
        ('[{"kind": "relative", "joints": ["left_wrist", "tail"], "direction": "above"}]', "tail"),
        ('[{"kind": "relative", "joints": ["left_wrist", "neck"]}]', "posebit 0"),
        ('[{"kind": "angle", "joints": ["neck"]}]', "posebit 0"),
        ('[{"kind": "distance", "joints": ["head", "neck"], "colour": 1}]', "unknown field"),
        ('[{"kind": "distance", "joints": ["head", "neck"], "name": "a,b"}]', "must match"),
        ('["torso_upright", "torso_upright"]', "duplicate"), ("[", "invalid JSON"),
    ]:
        f.write_text(bad)
        with pytest.raises(FormatError, match=match):
            load_posebits(f)
    for spec in ("thesis:0", "thesis:31", "generated", "generated:x", "no/such/file.json"):
        with pytest.raises(ConfigError):
            load_posebits(spec)


# ---------------------------------------------------------------------------- API
def test_config(server):
    status, headers, cfg = call(server, "GET", "/api/config")
    assert status == 200 and headers["Cache-Control"] == "no-store"
    bits = load_posebits("thesis:12")
    assert [b["question"] for b in cfg["posebits"]] == [p.question for p in bits]
    assert [len(p) for p in cfg["pages"]] == [10, 2]
    assert sum(cfg["pages"], []) == [p.name for p in bits]
    assert cfg["images"] == sorted(GOOD) and cfg["n_images"] == len(GOOD)
    assert {b["image"] for b in cfg["bad_images"]} == {"broken.jpg", "truncated.png", "link.png"}
    assert all(b["yes"] and b["no"] for b in cfg["posebits"])
    # captions in the question's words: how far each example is from the threshold
    knee = next(b for b in cfg["posebits"] if b["name"] == "right_knee_bent")
    assert knee["yes_note"].startswith("bent ") and knee["yes_note"].endswith("° from straight")
    assert cfg["mocap"] is False and "--mocap-db" in cfg["mocap_message"]


def test_pages_are_served_with_security_headers(server):
    for path in ("/", "/retrieval", "/static/app.js", "/static/retrieval.js", "/static/style.css"):
        status, headers, body = call(server, "GET", path)
        assert status == 200, path
        assert "default-src 'self'" in headers["Content-Security-Policy"]
        assert headers["X-Content-Type-Options"] == "nosniff"
    status, _, body = call(server, "GET", "/")
    assert b"/static/app.js" in body and b"<kbd>y</kbd>" in body


def test_login_answer_state_and_resume(server, servers, folder):
    names = sum(call(server, "GET", "/api/config")[2]["pages"], [])
    status, _, r = call(server, "POST", "/api/login", {"annotator": "  alice "})
    assert status == 200 and r["annotator"] == "alice" and r["resume"] == 0
    img0, img1 = sorted(GOOD)[:2]
    for k, n in enumerate(names):
        word = ("yes", "no", "skip")[k % 3]
        s, _, r = call(server, "POST", "/api/answer", {
            "annotator": "alice", "image": img0, "posebit": n, "answer": word, "seconds": 1.5})
        assert s == 200 and r["saved"]
    assert r["progress"]["images_done"] == 1 and r["progress"]["answers"] == len(names)
    con = sqlite3.connect(server.app.store.path)
    rows = con.execute("SELECT posebit, answer, seconds FROM answers WHERE annotator='alice' AND "
                       "image=?", (img0,)).fetchall()
    con.close()
    assert {p: (a, s) for p, a, s in rows} == {
        n: ((1, 0, None)[k % 3], 1.5) for k, n in enumerate(names)}
    s, _, st = call(server, "GET", "/api/state?annotator=alice&image=0")
    assert st["image"] == img0
    assert st["answers"][names[1]] == "no" and st["answers"][names[2]] == "skip"
    for n in names[:10]:  # first page of image 1 only
        call(server, "POST", "/api/answer", {"annotator": "alice", "image": img1, "posebit": n,
                                             "answer": "yes", "seconds": 0.5})
    assert call(server, "POST", "/api/login", {"annotator": "alice"})[2]["resume"] == 1
    s, _, st = call(server, "GET", "/api/state?annotator=alice&image=1")
    assert st["page"] == 1 and st["url"] == "/images/" + img1
    assert call(server, "POST", "/api/login", {"annotator": "bob"})[2]["resume"] == 0
    # a restarted server on the same database resumes at the same place
    again = servers(folder, load_posebits("thesis:12"), server.app.store.path, helpers=False)
    assert call(again, "POST", "/api/login", {"annotator": "alice"})[2]["resume"] == 1
    s, _, done = call(again, "GET", f"/api/state?annotator=alice&image={len(GOOD)}")
    assert s == 200 and done["done"] is True
    # the end screen's counts: what is still unanswered, and where the first gap is
    prog = done["progress"]
    assert prog["unanswered_images"] == len(GOOD) - 1
    assert prog["unanswered_questions"] == len(names) * len(GOOD) - len(names) - 10
    assert prog["resume"] == 1


@pytest.mark.parametrize("body, status", [
    ({"annotator": "alice", "image": "nope.png", "posebit": "torso_upright", "answer": "yes"}, 400),
    ({"annotator": "alice", "image": "a.png", "posebit": "nope", "answer": "yes"}, 400),
    ({"annotator": "alice", "image": "a.png", "posebit": "right_knee_bent", "answer": "maybe"},
     400),
    ({"annotator": "alice", "image": "a.png", "posebit": "right_knee_bent", "answer": "yes",
      "seconds": -3}, 400),
    ({"annotator": "", "image": "a.png", "posebit": "right_knee_bent", "answer": "yes"}, 400),
    ({"annotator": "nobody", "image": "a.png", "posebit": "right_knee_bent", "answer": "yes"}, 400),
])
def test_bad_answers_are_rejected(server, body, status):
    call(server, "POST", "/api/login", {"annotator": "alice"})
    before = server.app.store.answers()
    s, _, r = call(server, "POST", "/api/answer", body)
    assert s == status and "error" in r
    assert server.app.store.answers() == before


def test_bad_requests(server):
    port = server.port
    assert call(server, "GET", "/api/state?annotator=ghost&image=0")[0] == 400
    assert call(server, "GET", "/api/state?annotator=alice&image=99")[0] == 400
    assert call(server, "POST", "/api/login", raw=b"{nope", headers={
        "Content-Type": "application/json"})[0] == 400
    assert call(server, "POST", "/api/login", raw=b"[1]", headers={
        "Content-Type": "application/json"})[0] == 400
    assert call(server, "POST", "/api/login", raw=b'{"annotator": "x"}', headers={
        "Content-Type": "text/plain"})[0] == 415
    assert call(server, "POST", "/api/login", {"annotator": "x"},
                headers={"Origin": "http://evil.example"})[0] == 403
    assert call(server, "POST", "/api/login", {"annotator": "x"},
                headers={"Origin": f"http://127.0.0.1:{port}"})[0] == 200
    s, h, r = call(server, "POST", "/api/answer", raw=b"x" * (MAX_BODY + 1),
                   headers={"Content-Type": "application/json"})
    assert s == 413 and h.get("Connection") == "close"
    assert call(server, "GET", "/api/config", headers={"Host": "evil.example"})[0] == 421
    assert call(server, "GET", "/api/config", headers={"Host": f"localhost:{port}"})[0] == 200
    assert call(server, "POST", "/api/nothing", {})[0] == 404
    assert call(server, "GET", "/nothing")[0] == 404
    # the error page escapes what it repeats
    s, _, page = call(server, "GET", "/", headers={"Host": "<b>x</b>"})
    assert s == 421 and b"&lt;b&gt;" in page and b"<b>x</b>" not in page
    # no Content-Length: 411 (raw socket, http.client always sends one)
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(f"POST /api/login HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: "
                     "application/json\r\nConnection: close\r\n\r\n".encode())
        reply = b""
        while chunk := sock.recv(4096):
            reply += chunk
        assert reply.split(b" ")[1] == b"411"


def raw_exchange(port: int, data: bytes) -> bytes:
    """Send ``data`` on one connection and read until the server closes it."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(data)
        reply = b""
        while chunk := sock.recv(4096):
            reply += chunk
    return reply


def test_refused_bodies_are_not_read_as_requests(server):
    """A refused POST's body (here a whole JSON login request) must not run as a request."""
    port = server.port
    inner = json.dumps({"annotator": "mallory"}).encode()
    smuggled = (f"POST /api/login HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: "
                f"application/json\r\nContent-Length: {len(inner)}\r\n\r\n").encode() + inner
    for ctype, extra in (("text/plain", ""), ("application/json", "Origin: http://evil.example\r\n"),
                         ("application/json", "Transfer-Encoding: chunked\r\n")):
        head = (f"POST /api/login HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: {ctype}"
                f"\r\n{extra}Content-Length: {len(smuggled)}\r\n\r\n").encode()
        reply = raw_exchange(port, head + smuggled)
        assert reply.split(b" ")[1] in (b"400", b"403", b"415")
        assert reply.count(b"HTTP/1.1 ") == 1  # one answer: the body was not parsed
    get = (f"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: "
           f"{len(smuggled)}\r\n\r\n").encode()
    assert raw_exchange(port, get + smuggled).count(b"HTTP/1.1 ") == 1
    assert "mallory" not in server.app.store.annotators()


def test_files_only_from_the_image_folder(server, folder):
    for name in GOOD:
        from urllib.parse import quote

        s, h, body = call(server, "GET", "/images/" + quote(name))
        assert s == 200 and body == (folder / name).read_bytes(), name
        assert h["Content-Type"].startswith("image/")
    bad = ["/images/../secret.txt", "/images/%2e%2e/secret.txt", "/images/sub/../../secret.txt",
           "/images//etc/passwd", "/images/link.png", "/images/broken.jpg", "/images/notes.txt",
           "/images/.hidden/x.png", "/static/../server.py", "/static/%2e%2e/server.py",
           "/helpers/../index.json", "/helpers/index.json"]
    for path in bad:
        s, _, body = call(server, "GET", path)
        assert s == 404, path
        assert b"secret" not in body
    s, _, png = call(server, "GET", "/helpers/0_yes.png")
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert s == 200 and img.shape == (PANEL[1], 2 * PANEL[0] + 2, 3)


def test_concurrent_http_answers(server):
    names = sum(call(server, "GET", "/api/config")[2]["pages"], [])
    who = [f"worker{k}" for k in range(6)]
    errors = []

    def work(w):
        try:
            assert call(server, "POST", "/api/login", {"annotator": w})[0] == 200
            for n in names:
                s, _, _ = call(server, "POST", "/api/answer", {"annotator": w, "image": "b.png",
                                                               "posebit": n, "answer": "no"})
                assert s == 200
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(w,)) for w in who]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors
    for w in who:
        got = server.app.store.answers(w, "b.png")
        assert sorted(a.posebit for a in got) == sorted(names) and not any(a.answer for a in got)
    assert server.app.store.integrity_check() == "ok"


def test_port_in_use(server, folder, tmp_path):
    with pytest.raises(ConfigError, match="already in use"):
        AnnotationServer("127.0.0.1", server.port)
    cmd = [sys.executable, "-m", "posenet_hybrid.cli", "annotate", "--images",
           str(folder), "--db", str(tmp_path / "x.sqlite"), "--port", str(server.port),
           "--posebits", "thesis:3", "--no-helpers"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert f"port {server.port}" in proc.stderr and "already in use" in proc.stderr
    assert not (tmp_path / "x.sqlite").exists()  # it failed before touching anything


# ---------------------------------------------------------------------------- retrieval
def test_retrieval_and_mocap(servers, folder, tmp_path, mocap_dir):
    from posenet_hybrid.posebits.database import MoCapDatabase

    bits = load_posebits("thesis:3")
    srv = servers(folder, bits, tmp_path / "r.sqlite", helpers=False, mocap_db=mocap_dir)
    names = [p.name for p in bits]
    # majority labels (a.png, b.png, my photo é.png, sub/c.jpg) over 3 posebits
    plan = {"a.png": [1, 0, 1], "b.png": [1, 0, 1], "my photo é.png": [1, 1, 1],
            "sub/c.jpg": [1, None, 0]}  # None: left unanswered
    for who in ("x", "y", "z"):
        call(srv, "POST", "/api/login", {"annotator": who})
    for img, labels in plan.items():
        for n, v in zip(names, labels, strict=True):
            if v is None:
                continue
            for who, flip in (("x", False), ("y", False), ("z", True)):  # z is outvoted
                word = "yes" if bool(v) != flip else "no"
                call(srv, "POST", "/api/answer", {"annotator": who, "image": img, "posebit": n,
                                                  "answer": word})
    images = sorted(GOOD)
    s, _, r = call(srv, "GET", "/api/retrieval?image=0&bits=" + ",".join(names))
    assert s == 200 and r["complete"] and r["image"] == "a.png"
    assert [m["image"] for m in r["matches"]] == ["b.png"] and r["n_matches"] == 1
    assert r["posebytes"] == [{"rank": 0, "bits": "101", "count": 1}]
    # incomplete query: completions 1?0 → 100, 110 (no image has either: count 0)
    q = images.index("sub/c.jpg")
    s, _, r = call(srv, "GET", f"/api/retrieval?image={q}&bits=" + ",".join(names))
    assert not r["complete"] and r["bits"][names[1]] is None
    assert [p["bits"] for p in r["posebytes"]] == ["100", "110"] and r["matches"] == []
    # with 2 posebits (bit 1 dropped) the query is complete: 1?0 → 10
    s, _, r = call(srv, "GET", f"/api/retrieval?image={q}&bits={names[0]},{names[2]}")
    assert r["complete"] and r["matches"] == []
    # query "a.png" on bit 0 and 1 only: 10 → a, b; "my photo" is 11
    s, _, r = call(srv, "GET", f"/api/retrieval?image=1&bits={names[0]},{names[1]}")
    assert [m["image"] for m in r["matches"]] == ["a.png"]
    # MoCap classes: counted against the posebits of every database pose
    db = MoCapDatabase.load(mocap_dir)
    truth = evaluate(bits, db.joints, db.skeleton)
    s, _, r = call(srv, "GET", "/api/retrieval?image=0&bits=" + ",".join(names))
    want = (truth == torch.tensor([True, False, True])).all(1)
    cls = r["mocap"]["classes"][0]
    assert r["mocap"]["available"] and cls["count"] == int(want.sum())
    assert len(cls["poses"]) == min(6, int(want.sum()))
    assert all(p["png"].startswith("data:image/png;base64,") for p in cls["poses"])
    for bad in ("image=99", "image=0&bits=nope", "image=x", "image=0&k=0"):
        assert call(srv, "GET", "/api/retrieval?" + bad)[0] in (400, 404), bad


def test_mocap_database_missing_degrades(servers, folder, tmp_path):
    srv = servers(folder, load_posebits("thesis:2"), tmp_path / "m.sqlite", helpers=False,
                  mocap_db=tmp_path / "no_such_db")
    cfg = call(srv, "GET", "/api/config")[2]
    assert cfg["mocap"] is False and "Cannot read the MoCap database" in cfg["mocap_message"]
    s, _, r = call(srv, "GET", "/api/retrieval?image=0")
    assert s == 200 and r["mocap"]["available"] is False and r["mocap"]["classes"] == []


# ---------------------------------------------------------------------------- helpers
def test_helper_poses_show_the_bit_true_and_false():
    from posenet_hybrid.annotate.helpers import candidate_poses

    skel = thesis31()
    bits = list(THESIS_POOL)
    x = candidate_poses(skel, n_random=150, seed=3)
    J = KinematicChain(skel, dtype=torch.float64).joint_positions(x)
    pairs = find_examples(bits, J, skel)
    truth = evaluate(bits, J, skel)
    f = features(bits, J, skel)
    cleared = 0
    for k, (p, (yes, no)) in enumerate(zip(bits, pairs, strict=True)):
        assert yes is not None and no is not None, p.name
        assert bool(truth[yes, k]) and not bool(truth[no, k]), p.name
        cleared += all(abs(float(f[i, k]) - p.threshold) >= MARGIN[p.kind] / 4 for i in (yes, no))
    assert cleared >= 25  # nearly every pair is well clear of the threshold

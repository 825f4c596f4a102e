"""The posebit annotation web app (thesis §6.6, Fig. 6.8), served by the ``annotate`` command.

``posenet-hybrid annotate --images DIR --posebits SET --db labels.sqlite`` serves, on
``http://127.0.0.1:8765/`` by default, a page that shows one image at a time with the
questions of the posebit set (``Posebit.question``), at most 10 per page as in the
thesis, each with helper pictures (:mod:`.helpers`) of a pose where the answer is yes and
one where it is no. Annotators give their name once; every answer is stored at once in
the SQLite database (:mod:`.store`), and coming back with the same name continues at
the first image with unanswered questions. ``/retrieval`` shows the images whose merged
answers share a chosen image's posebyte (Fig. 6.15; the two most frequent completions
when answers are missing) and, with ``--mocap-db``, MoCap poses of that class as stick
figures (Fig. 6.13). ``posenet-hybrid annotate export --db labels.sqlite --out labels.csv``
writes the labels (:mod:`.export`).

Keyboard: ``y`` yes, ``n`` no, ``s`` skip (and move to the next question); ``↓``/``j``
and ``↑``/``k`` move between questions; ``→`` or ``Enter`` next page (after the last page:
next image), ``←`` or ``b`` back; ``z`` (or a click on the image) zooms the image.
Leaving a page or an image with unanswered questions first selects the first of them and
warns (a second ``Enter`` leaves them unanswered); the end screen counts the images and
questions still unanswered (the server's ``progress``) and links to the first of them.

HTTP API (JSON; the page uses nothing else):

=======================  ======================================================
``GET /api/config``      posebits (name, question, helper pictures), pages,
                         image count, unreadable images, messages
``POST /api/login``      ``{"annotator"}`` → resume position and progress (``progress``:
                         images/answers done, ``unanswered_images``,
                         ``unanswered_questions``, ``resume`` = first such image)
``GET /api/state``       ``?annotator=&image=i`` → image ``i``, its answers, progress
``POST /api/answer``     ``{"annotator", "image", "posebit", "answer": "yes"|"no"|"skip",
                         "seconds"}`` → progress
``GET /api/retrieval``   ``?image=i&bits=a,b,...`` → posebytes, matching images,
                         MoCap poses
``GET /images/<name>``   an image of the folder (only the scanned, readable ones)
``GET /helpers/<file>``  a helper picture
=======================  ======================================================

Security: binds to 127.0.0.1 unless told otherwise; on a loopback address requests
must name it in ``Host`` (no DNS rebinding); POSTs must be ``application/json`` from
the same origin and at most :data:`MAX_BODY` bytes; files are served only from the
image folder (paths resolved and checked to stay inside, and only scanned images),
the helper folder and the package's static folder; the pages insert all text as text
(never as HTML) under a strict Content-Security-Policy.
"""

from __future__ import annotations

import errno
import ipaddress
import json
import logging
import mimetypes
import signal
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, quote, unquote, urlsplit

from ..errors import ConfigError, PosenetError

log = logging.getLogger("posenet_hybrid.annotate")

MAX_BODY = 64 * 1024
PAGE_SIZE = 10
_HERE = Path(__file__).resolve().parent
STATIC_DIR, TEMPLATE_DIR = _HERE / "static", _HERE / "templates"
_PAGES = {"/": "index.html", "/index.html": "index.html", "/retrieval": "retrieval.html"}
_ANSWERS = {"yes": True, "no": False, "skip": None}
_CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
        "object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'")


class HTTPError(Exception):
    """An error answered to the client with ``status`` and ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status, self.message = status, message


class AnnotationApp:
    """Everything the server knows: images, posebits, pages, helpers, store, MoCap.

    Args:
        images_dir: the image folder (scanned recursively, :func:`~.scan_images`).
        posebits: the posebit set (``Posebit`` s, e.g. :func:`~.load_posebits`).
        db: the SQLite file (:class:`~.store.AnnotationStore`).
        helpers_dir: cache of the helper pictures (default: ``.posebit_helpers`` next to
            ``db``); ``None`` with ``helpers=False`` shows no pictures.
        mocap_db: optional folder of a saved
            :class:`~posenet_hybrid.posebits.database.MoCapDatabase`.
        page_size: questions per page (1–10).
        helpers: generate/show helper pictures.
        helper_random: random candidate poses of each kind for the helper pictures
            (:func:`~.helpers.candidate_poses`).
    """

    def __init__(self, images_dir, posebits, db, helpers_dir=None, mocap_db=None,
                 page_size: int = PAGE_SIZE, helpers: bool = True, helper_random: int = 1500):
        from . import scan_images
        from .store import AnnotationStore

        if not 1 <= int(page_size) <= PAGE_SIZE:
            raise ConfigError(f"page size must be between 1 and {PAGE_SIZE}, got {page_size}")
        self.root = Path(images_dir).resolve()
        self.images, self.bad = scan_images(images_dir)
        for name, why in self.bad:
            log.warning("skipping unreadable image %s: %s", name, why)
        self.image_index = {n: i for i, n in enumerate(self.images)}
        self.posebits = list(posebits)
        if not self.posebits:
            raise ConfigError("the posebit set is empty")
        self.names = [p.name for p in self.posebits]
        self.by_name = {p.name: p for p in self.posebits}
        self.pages = [self.names[i:i + page_size] for i in range(0, len(self.names), page_size)]
        self.store = AnnotationStore(db)
        self.store.register_posebits(self.posebits)
        self.store.register_images(self.images)
        self.messages: list[str] = []
        if not self.images:
            self.messages.append(f"No readable images in {self.root}.")
        self.helper_dir, self.helpers = None, {}
        if helpers:
            try:
                from .helpers import helper_pictures

                cache = (Path(helpers_dir) if helpers_dir
                         else Path(db).resolve().parent / ".posebit_helpers")
                self.helper_dir, self.helpers = helper_pictures(self.posebits, cache,
                                                                n_random=helper_random)
            except (OSError, PosenetError) as e:
                log.warning("no helper pictures: %s", e)
                self.messages.append(f"Helper pictures are unavailable: {e}")
        self.helper_files = {f for v in self.helpers.values() for f in (v["yes"], v["no"]) if f}
        self.mocap, self.mocap_bits, self.mocap_message = None, None, ""
        self._load_mocap(mocap_db)

    # ------------------------------------------------------------------ MoCap
    def _load_mocap(self, path) -> None:
        if path is None:
            self.mocap_message = ("No MoCap database given (start the server with --mocap-db "
                                  "FOLDER, a saved MoCapDatabase, to see MoCap poses here).")
            return
        try:
            from ..posebits.database import MoCapDatabase

            self.mocap = MoCapDatabase.load(path)
            self.mocap_bits = self.mocap.posebits(self.posebits)
            self.mocap_message = f"{len(self.mocap)} MoCap poses from {path}."
        except ImportError as e:
            self.mocap_message = f"The MoCap database module is unavailable ({e})."
        except (OSError, PosenetError) as e:
            self.mocap_message = f"Cannot read the MoCap database: {e}"
        if self.mocap is None:
            log.warning("%s", self.mocap_message)

    # ------------------------------------------------------------------ views
    def image_url(self, name: str) -> str:
        return "/images/" + quote(name)

    def config(self) -> dict:
        """The page's configuration: posebits with questions and helpers, pages, images."""
        from ..posebits.definitions import describe_feature

        def note(p, h, side):  # the example's feature in the question's words
            value = h.get(f"{side}_feature")
            return describe_feature(p, value) if h.get(side) and value is not None else None

        bits = []
        for p in self.posebits:
            h = self.helpers.get(p.name, {})
            bits.append({"name": p.name, "question": p.question or p.name,
                         "yes": "/helpers/" + h["yes"] if h.get("yes") else None,
                         "no": "/helpers/" + h["no"] if h.get("no") else None,
                         "yes_note": note(p, h, "yes"), "no_note": note(p, h, "no")})
        return {"posebits": bits, "pages": self.pages, "n_images": len(self.images),
                "images": self.images,
                "bad_images": [{"image": n, "reason": r} for n, r in self.bad],
                "messages": self.messages, "mocap": self.mocap is not None,
                "mocap_message": self.mocap_message}

    def _annotator(self, name) -> str:
        from .store import check_annotator

        try:
            name = check_annotator(name if isinstance(name, str) else "")
        except ConfigError as e:
            raise HTTPError(400, str(e)) from None
        return name

    def progress(self, annotator: str) -> dict:
        done = self.store.answered(annotator, self.names)
        counts = [done.get(n, 0) for n in self.images]
        m = len(self.names)
        done = sum(c >= m for c in counts)
        return {"images_total": len(self.images), "images_done": done,
                "answers": sum(counts), "questions_total": m * len(self.images),
                "unanswered_images": len(self.images) - done,
                "unanswered_questions": m * len(self.images) - sum(counts),
                "resume": next((i for i, c in enumerate(counts) if c < m), len(self.images))}

    def login(self, body: dict) -> dict:
        name = self._annotator(body.get("annotator"))
        self.store.add_annotator(name)
        log.info("annotator %r logged in", name)
        prog = self.progress(name)
        return {"annotator": name, "resume": prog["resume"], "progress": prog}

    def state(self, annotator, index) -> dict:
        name = self._annotator(annotator)
        if name not in self.store.annotators():
            raise HTTPError(400, f"unknown annotator {name!r}: log in first")
        i = _int(index, "image", 0, len(self.images))
        out = {"index": i, "progress": self.progress(name), "done": i == len(self.images)}
        if i < len(self.images):
            image = self.images[i]
            answers = {a.posebit: _word(a.answer) for a in self.store.answers(name, image)
                       if a.posebit in self.by_name}
            page = next((k for k, pg in enumerate(self.pages)
                         if any(n not in answers for n in pg)), 0)
            out.update(image=image, url=self.image_url(image), answers=answers, page=page)
        return out

    def answer(self, body: dict) -> dict:
        name = self._annotator(body.get("annotator"))
        image, posebit, word = body.get("image"), body.get("posebit"), body.get("answer")
        if image not in self.image_index:
            raise HTTPError(400, f"unknown image {image!r}")
        if posebit not in self.by_name:
            raise HTTPError(400, f"unknown posebit {posebit!r}")
        if word not in _ANSWERS:
            raise HTTPError(400, "answer must be 'yes', 'no' or 'skip'")
        try:
            self.store.record(image, posebit, name, _ANSWERS[word], body.get("seconds", 0.0))
        except ConfigError as e:
            raise HTTPError(400, str(e)) from None
        return {"saved": True, "progress": self.progress(name)}

    def retrieval(self, index, bits=None, k=60) -> dict:
        """Images sharing image ``index``'s posebyte over the posebits ``bits`` (Fig. 6.15).

        Labels are the annotators' majority (:func:`~.export.merge_answers`); only images
        whose chosen bits are all known take part. With unknown bits in the query the two
        best completions are matched (:func:`~.export.top_completions`), through
        :func:`~posenet_hybrid.posebits.retrieval.retrieve`. With a MoCap database, up to
        6 poses of each matched class are drawn as stick figures (Fig. 6.13).
        """
        import numpy as np
        import torch

        from ..posebits.retrieval import retrieve
        from .export import merge_answers, top_completions

        i = _int(index, "image", 0, len(self.images) - 1)
        names = [b for b in (bits.split(",") if bits else self.pages[0]) if b]
        unknown = [b for b in names if b not in self.by_name]
        if unknown or not names:
            raise HTTPError(400, f"unknown posebit(s) {unknown}" if unknown else "no posebits")
        if len(names) > 62:
            raise HTTPError(400, "at most 62 posebits make a posebyte")
        k = _int(k, "k", 1, 1000)
        lab = merge_answers(self.store.answers(), self.images, names).label
        complete = (lab >= 0).all(1)
        complete[i] = False
        pool = np.nonzero(complete)[0]
        tops = top_completions(lab[i], lab[pool], n_top=2)
        show = lambda b: "".join("1" if v else "0" for v in b)
        out = {"index": i, "image": self.images[i], "url": self.image_url(self.images[i]),
               "posebits": names, "bits": {n: (None if v < 0 else int(v)) for n, v in zip(
                   names, lab[i], strict=True)}, "complete": bool((lab[i] >= 0).all()),
               "posebytes": [{"rank": r, "bits": show(b), "count": c}
                             for r, (b, c) in enumerate(tops)],
               "matches": [], "n_matches": 0, "candidates": int(len(pool))}
        if len(pool):
            ranked = (torch.tensor(np.stack([b for b, _ in tops]))[None],
                      -torch.arange(len(tops), dtype=torch.float32)[None])
            r = retrieve(ranked, torch.tensor(lab[pool] == 1), k=k, n_top=len(tops))
            out["n_matches"] = int(r.n_matches[0])
            out["matches"] = [{"index": int(pool[j]), "image": self.images[pool[j]],
                               "url": self.image_url(self.images[pool[j]]), "rank": int(rk)}
                              for j, rk, ok in zip(r.index[0].tolist(), r.rank[0].tolist(),
                                                   r.mask[0].tolist(), strict=True) if ok]
        out["mocap"] = self._mocap_view(names, tops)
        return out

    def _mocap_view(self, names, tops) -> dict:
        from .helpers import mocap_examples

        if self.mocap is None:
            return {"available": False, "message": self.mocap_message, "classes": []}
        bits = self.mocap_bits[:, [self.names.index(n) for n in names]]
        return {"available": True, "message": self.mocap_message,
                "classes": mocap_examples(self.mocap, bits, [b for b, _ in tops])}

    # ------------------------------------------------------------------ files
    def image_file(self, name: str) -> Path:
        """The file of a scanned image; resolved and checked to stay in the image folder."""
        if name not in self.image_index:
            raise HTTPError(404, "no such image")
        path = (self.root / name).resolve()
        if not path.is_relative_to(self.root) or not path.is_file():
            raise HTTPError(404, "no such image")
        return path

    def helper_file(self, name: str) -> Path:
        if self.helper_dir is None or name not in self.helper_files:
            raise HTTPError(404, "no such helper picture")
        return self.helper_dir / name


def _int(value, what: str, lo: int, hi: int) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise HTTPError(400, f"{what} must be an integer") from None
    if not lo <= v <= hi:
        raise HTTPError(400 if hi >= lo else 404, f"{what} must be between {lo} and {hi}")
    return v


def _word(answer: bool | None) -> str:
    return "skip" if answer is None else "yes" if answer else "no"


# ---------------------------------------------------------------------- HTTP handler
class _Handler(BaseHTTPRequestHandler):
    server_version = "posebit-annotate/1"
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True  # headers and body go out as two writes: no 40 ms stall

    @property
    def app(self) -> AnnotationApp:
        return self.server.app

    def log_message(self, fmt, *args):  # route the access log to logging (quiet by default)
        log.debug("%s %s", self.address_string(), fmt % args)

    # -------------------------------------------------------------- responses
    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Content-Security-Policy", _CSP)
        self.send_header("Cache-Control", "private, max-age=3600" if cache else "no-store")
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, obj, status: int = 200) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json; charset=utf-8")

    def _file(self, path: Path, cache: bool = False) -> None:
        ctype = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        if ctype.startswith("text/") or ctype == "application/javascript":
            ctype += "; charset=utf-8"
        try:
            data = path.read_bytes()
        except OSError:
            raise HTTPError(404, "file not readable") from None
        self._send(200, data, ctype, cache)

    def _error(self, status: int, message: str) -> None:
        import html

        if self.path.startswith("/api/"):
            self._json({"error": message}, status)
        else:
            body = (f"<!doctype html><meta charset='utf-8'><title>{status}</title>"
                    f"<h1>{status}</h1><p>{html.escape(message)}</p>")
            self._send(status, body.encode(), "text/html; charset=utf-8")

    # -------------------------------------------------------------- checks
    def _check_host(self) -> None:
        """On loopback, ``Host`` must name this server (blocks DNS-rebinding pages)."""
        if not self.server.loopback:
            return
        host = (self.headers.get("Host") or "").lower()
        if host not in self.server.allowed_hosts:
            raise HTTPError(421, f"unexpected Host header {host!r}")

    def _body(self) -> dict:
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise HTTPError(415, "POST bodies must be application/json")
        origin = self.headers.get("Origin")
        if origin and urlsplit(origin).netloc.lower() != (self.headers.get("Host") or "").lower():
            raise HTTPError(403, "cross-origin request refused")
        if self.headers.get("Transfer-Encoding"):
            raise HTTPError(400, "Transfer-Encoding is not accepted; send a Content-Length")
        length = self.headers.get("Content-Length")
        if length is None:
            raise HTTPError(411, "Content-Length required")
        try:
            n = int(length)
        except ValueError:
            raise HTTPError(400, "bad Content-Length") from None
        if n < 0:
            raise HTTPError(400, "bad Content-Length")
        if n > MAX_BODY:
            raise HTTPError(413, f"request body over {MAX_BODY} bytes")
        data = self.rfile.read(n)
        self._consumed = True
        try:
            body = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise HTTPError(400, "body is not valid JSON") from None
        if not isinstance(body, dict):
            raise HTTPError(400, "body must be a JSON object")
        return body

    # -------------------------------------------------------------- routes
    def _dispatch(self, method: str) -> None:
        # A body left unread must never be parsed as the next request on this connection
        # (request smuggling past the checks): such connections close after the answer.
        self._consumed = method != "POST"
        if self.headers.get("Transfer-Encoding") or (
                method != "POST" and self.headers.get("Content-Length", "0").strip() != "0"):
            self.close_connection = True
        try:
            self._check_host()
            url = urlsplit(self.path)
            path, query = url.path, {k: v[-1] for k, v in parse_qs(url.query).items()}
            if method == "POST":
                routes = {"/api/login": self.app.login, "/api/answer": self.app.answer}
                if path not in routes:
                    raise HTTPError(404, "no such endpoint")
                self._json(routes[path](self._body()))
            elif path in _PAGES:
                self._file(TEMPLATE_DIR / _PAGES[path])
            elif path.startswith("/static/"):
                name = unquote(path[len("/static/"):])
                if name not in self.server.static_files:
                    raise HTTPError(404, "no such file")
                self._file(STATIC_DIR / name)
            elif path.startswith("/images/"):
                self._file(self.app.image_file(unquote(path[len("/images/"):])))
            elif path.startswith("/helpers/"):
                self._file(self.app.helper_file(unquote(path[len("/helpers/"):])), cache=True)
            elif path == "/api/config":
                self._json(self.app.config())
            elif path == "/api/state":
                self._json(self.app.state(query.get("annotator"), query.get("image", 0)))
            elif path == "/api/retrieval":
                self._json(self.app.retrieval(query.get("image", 0), query.get("bits"),
                                              query.get("k", 60)))
            elif path == "/favicon.ico":
                self._send(204, b"", "image/x-icon")
            else:
                raise HTTPError(404, "not found")
        except HTTPError as e:
            self.close_connection = self.close_connection or not self._consumed
            self._error(e.status, e.message)
        except Exception as e:  # noqa: BLE001 - answer 500 and keep serving
            log.exception("error serving %s %s", method, self.path)
            self.close_connection = self.close_connection or not self._consumed
            self._error(500, f"internal error: {type(e).__name__}")

    def do_GET(self):  # noqa: N802 - http.server's naming
        self._dispatch("GET")

    def do_HEAD(self):  # noqa: N802
        self._dispatch("GET")

    def do_POST(self):  # noqa: N802
        self._dispatch("POST")


class AnnotationServer(ThreadingHTTPServer):
    """Threaded HTTP server of an :class:`AnnotationApp` (``app`` may be set after binding).

    Raises:
        ConfigError: the port is in use (another annotation server?) or the address is bad.
    """

    daemon_threads = True

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, app: AnnotationApp | None = None):
        self.app = app
        try:
            super().__init__((host, int(port)), _Handler)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ConfigError(
                    f"port {port} on {host} is already in use: another annotation server (or "
                    f"another program) is running there; stop it or choose another --port"
                ) from None
            raise ConfigError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
        self.port = self.server_address[1]
        try:
            self.loopback = ipaddress.ip_address(host.strip("[]")).is_loopback
        except ValueError:
            self.loopback = host == "localhost"
        names = {host.lower(), "localhost", "127.0.0.1", "[::1]"}
        self.allowed_hosts = {f"{h}:{self.port}" for h in names} | ({host.lower(), "localhost"}
                                                                     if self.port == 80 else set())
        self.static_files = {p.name for p in STATIC_DIR.iterdir() if p.is_file()}
        self.url = f"http://{f'[{host}]' if ':' in host else host}:{self.port}/"

    def handle_error(self, request, client_address):
        """A client that went away is routine (debug log); anything else is logged in full."""
        if isinstance(sys.exc_info()[1], ConnectionError):
            log.debug("client %s disconnected", client_address)
        else:
            log.exception("error with a request from %s", client_address)

    def start_background(self) -> threading.Thread:
        """Serve in a daemon thread (tests); stop with ``shutdown()`` then ``server_close()``."""
        t = threading.Thread(target=self.serve_forever, name="annotate-server", daemon=True)
        t.start()
        return t


# --------------------------------------------------------------------------- serving
def serve(images, db, *, posebits="thesis", host: str = "127.0.0.1", port: int = 8765,
          helpers_dir=None, helpers: bool = True, helper_poses: int = 1500, mocap_db=None,
          page_size: int = PAGE_SIZE) -> None:
    """Serve an annotation campaign until Ctrl-C or SIGTERM (``posenet-hybrid annotate``).

    Binds first (a used port fails at once, before anything is read or created), then
    prepares the posebits and images of :class:`AnnotationApp` and prints the address.

    Args:
        images: folder of the images to label.
        db: SQLite file of the answers (created if missing).
        posebits: a spec of :func:`~posenet_hybrid.annotate.load_posebits` or a list of posebits.
        host, port: the address to bind (127.0.0.1 unless told otherwise).
        helpers_dir, helpers, helper_poses, mocap_db, page_size: see :class:`AnnotationApp`.

    Raises:
        ConfigError: the port is in use or the address is bad; bad posebit specs.
    """
    from . import load_posebits

    posebits = load_posebits(posebits) if isinstance(posebits, (str, Path)) else list(posebits)
    server = AnnotationServer(host, port)  # bind first: a used port fails at once
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)  # stop as on Ctrl-C
    try:
        print(f"preparing {len(posebits)} posebits and the images in {images} ...", flush=True)
        server.app = AnnotationApp(images, posebits, db, helpers_dir, mocap_db, page_size,
                                   helpers=helpers, helper_random=helper_poses)
        app = server.app
        print(f"{len(app.images)} images, {len(app.bad)} unreadable (skipped), "
              f"{len(posebits)} posebits in {len(app.pages)} pages; answers go to {db}")
        for name, why in app.bad:
            print(f"  skipped {name}: {why}")
        print(f"open {server.url}  (Ctrl-C stops; every answer is already saved)", flush=True)
        server.serve_forever()
    except KeyboardInterrupt:
        print("\nstopped", flush=True)
    finally:
        server.server_close()


def _interrupt(signum, frame):
    raise KeyboardInterrupt

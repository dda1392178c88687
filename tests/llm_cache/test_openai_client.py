"""The chat-completions client against a real HTTP server on 127.0.0.1 started here.

Every request loop is bounded (max_retries small) and the server only listens on loopback."""

import hashlib
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from qsne_jax.llm_cache.backends import OpenAIBackend, RateLimiter

ANSWER = "Obstacle cluster on right-front at 2-3 m; recommend slight left turn."


class _Server:
    """Speaks POST /<mode>/chat/completions; counts requests per mode."""

    def __init__(self):
        self.counts: dict[str, int] = {}
        self.bodies: list[dict] = []
        self.headers: list[dict] = []
        self.stop = threading.Event()
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):  # keep pytest output clean
                pass

            def _send(self, status, body: bytes, extra=()):
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                for k, v in extra:
                    self.send_header(k, v)
                self.end_headers()
                try:
                    self.wfile.write(body)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def do_POST(self):
                mode, _, rest = self.path.strip("/").partition("/")
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with outer.lock:
                    n = outer.counts.get(mode, 0) + 1
                    outer.counts[mode] = n
                    outer.bodies.append(body)
                    outer.headers.append(dict(self.headers))
                if rest != "chat/completions":
                    return self._send(404, b'{"error": "not found"}')
                ok = json.dumps({"choices": [{"message": {"role": "assistant", "content": ANSWER}}]}).encode()
                if mode == "ok":
                    return self._send(200, ok)
                if mode == "slow":
                    outer.stop.wait(1.0)  # past the client's timeout; returns early at shutdown
                    return self._send(200, ok)
                if mode == "error500":
                    return self._send(500, b'{"error": "internal"}')
                if mode == "malformed":
                    return self._send(200, b'{"choices": [ {"message": ')
                if mode == "nochoices":
                    return self._send(200, b'{"id": "x"}')
                if mode == "ratelimit":  # two 429s, then an answer
                    if n <= 2:
                        return self._send(429, b'{"error": "rate"}', [("Retry-After", "0")])
                    return self._send(200, ok)
                if mode == "build":  # a fifth of the prompts always fail
                    prompt = body["messages"][-1]["content"]
                    if int(hashlib.sha256(prompt.encode()).hexdigest(), 16) % 5 == 0:
                        return self._send(500, b'{"error": "down"}')
                    return self._send(200, ok)
                if mode == "unauthorized":
                    return self._send(401, b'{"error": "bad key"}')
                return self._send(400, b"{}")

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def url(self, mode: str) -> str:
        return f"http://127.0.0.1:{self.port}/{mode}"

    def close(self):
        self.stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture(scope="module")
def server():
    s = _Server()
    yield s
    s.close()


def _client(server, mode, **kw):
    kw.setdefault("timeout_s", 0.5)
    kw.setdefault("max_retries", 2)
    kw.setdefault("backoff_s", 0.01)
    kw.setdefault("rate_per_s", 0)
    return OpenAIBackend(base_url=server.url(mode), model="test-model", **kw)


def test_normal_answer_and_request_shape(server, monkeypatch):
    monkeypatch.setenv("QSNE_TEST_KEY", "sk-test")
    a = _client(server, "ok", api_key_env="QSNE_TEST_KEY").query("hello prompt")
    assert a.ok and a.text == ANSWER and a.attempts == 1 and a.error == ""
    body, headers = server.bodies[-1], server.headers[-1]
    assert body["model"] == "test-model"
    assert body["temperature"] == 0.2 and body["max_tokens"] == 96
    assert body["messages"][-1] == {"role": "user", "content": "hello prompt"}
    assert headers["Authorization"] == "Bearer sk-test"


def test_no_key_no_authorization_header(server, monkeypatch):
    monkeypatch.delenv("QSNE_TEST_KEY", raising=False)
    assert _client(server, "ok", api_key_env="QSNE_TEST_KEY").query("p").ok
    assert "Authorization" not in server.headers[-1]


def test_slow_answer_times_out_then_fails(server):
    t0 = time.monotonic()
    a = _client(server, "slow", timeout_s=0.2, max_retries=1).query("p")
    elapsed = time.monotonic() - t0
    assert not a.ok and a.text == "" and "timeout" in a.error
    assert a.attempts == 2 and server.counts["slow"] == 2
    assert elapsed < 1.5  # two 0.2 s attempts plus backoff, not the server's 1 s each


def test_500_is_retried_then_recorded_failed(server):
    a = _client(server, "error500", max_retries=2).query("p")
    assert not a.ok and "HTTP 500" in a.error
    assert a.attempts == 3 and server.counts["error500"] == 3


@pytest.mark.parametrize("mode", ["malformed", "nochoices"])
def test_malformed_json_is_retried_then_failed(server, mode):
    a = _client(server, mode, max_retries=1).query("p")
    assert not a.ok and "malformed" in a.error
    assert server.counts[mode] == 2


def test_429_is_retried_until_success(server):
    a = _client(server, "ratelimit", max_retries=3).query("p")
    assert a.ok and a.text == ANSWER
    assert a.attempts == 3 and server.counts["ratelimit"] == 3


def test_401_is_not_retried(server):
    a = _client(server, "unauthorized", max_retries=3).query("p")
    assert not a.ok and "HTTP 401" in a.error
    assert a.attempts == 1 and server.counts["unauthorized"] == 1


def test_connection_refused_is_a_failure_not_an_exception():
    # A port nobody listens on (bound then closed), on loopback.
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    a = OpenAIBackend(base_url=f"http://127.0.0.1:{port}/v1", max_retries=1, backoff_s=0.01, rate_per_s=0).query("p")
    assert not a.ok and "connection" in a.error and a.attempts == 2


def test_rate_limiter_spaces_requests():
    clock = [0.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        clock[0] += dt

    rl = RateLimiter(4.0, clock=lambda: clock[0], sleep=sleep)
    for _ in range(5):
        rl.wait()
    assert clock[0] == pytest.approx(1.0)  # 5 starts at 4/s: 0, .25, .5, .75, 1.0
    assert slept == pytest.approx([0.25] * 4)


def test_bad_base_url():
    with pytest.raises(ValueError):
        OpenAIBackend(base_url="ftp://x")


def test_build_with_openai_backend_records_failures(server, tmp_path):
    from qsne_jax.agent.semantic_cache import load_cache
    from qsne_jax.llm_cache.build import build_cache
    from qsne_jax.llm_cache.sentence_encoders import HashingEncoder
    from qsne_jax.llm_cache.situations import synthetic_situations

    s = synthetic_situations(seed=1, n_per_condition=80)
    client = _client(server, "build", max_retries=1)
    rep = build_cache(s, client, HashingEncoder(), tmp_path / "o.npz", k=24, workers=3, progress=False, log=lambda *a: None)
    c = load_cache(tmp_path / "o.npz")
    assert c.manifest["backend"] == "openai" and c.manifest["model"] == "test-model"
    assert c.manifest["generation"]["temperature"] == 0.2 and c.manifest["generation"]["max_tokens"] == 96
    assert 0 < rep.n_failed < 24 and int(c.failed.sum()) == rep.n_failed
    assert np.all(c.embeddings[c.failed] == 0) and np.all(np.linalg.norm(c.embeddings[~c.failed], axis=1) > 0.99)
    assert set(c.field_sector[~c.failed]) == {"right-front"} and set(c.field_action[~c.failed]) == {"slight left turn"}
    n_req = server.counts["build"]
    assert n_req == (24 - rep.n_failed) + 2 * rep.n_failed  # the failed ones were retried once


def test_profile_llm_command_against_local_server(server, tmp_path, capsys):
    import tomllib

    from qsne_jax.cli import main

    cfg = tmp_path / "lat.toml"
    assert main(["profile-llm", "--backend", "openai", "--base-url", server.url("ok"), "--model", "m",
                 "--encoder", "hashing", "--n", "6", "--rate-limit", "0", "--write-config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "round trip" in out and "6 ok" in out
    sem = tomllib.loads(cfg.read_text())["semantic"]
    assert 0 < sem["latency_median_s"] < sem["latency_p95_s"] < 3.0

"""Describer backends: who turns a ``Query`` into a sentence.

- ``RulesBackend``: the offline default, a deterministic stand-in for an LLM (``rules.py``).
- ``OpenAIBackend``: the OpenAI-compatible chat-completions HTTP API, standard library only
  (``http.client``). One client covers GPT-4o and local servers that speak the same API
  (Ollama, llama.cpp server, vLLM). Paper settings: temperature 0.2, 96 tokens, 3.0 s timeout.

Every backend has ``name`` (for the manifest and the resume sidecar), ``model`` and
``query(q) -> Answer``; ``query`` never raises for a failed call: it returns
``Answer(ok=False, error=...)`` after its retries, and the cache records the failure.
"""

from __future__ import annotations

import http.client
import json
import os
import socket
import ssl
import threading
import time
import urllib.parse
from dataclasses import dataclass, field
from typing import Protocol

from qsne_jax.llm_cache.prompt import Query
from qsne_jax.llm_cache.rules import RULES_VERSION, describe


@dataclass(frozen=True)
class Answer:
    """One backend answer.

    text: the response ("" when failed). ok: False when every attempt failed.
    error: the last attempt's failure ("" when ok). attempts: HTTP requests made (1 for rules).
    latency_s: wall time of the whole query, retries and backoff included.
    """

    text: str
    ok: bool
    error: str = ""
    attempts: int = 1
    latency_s: float = 0.0


class Backend(Protocol):
    name: str
    model: str

    def query(self, q: Query) -> Answer: ...


class RulesBackend:
    """Deterministic describer; reads the numbers of the query, not the prompt text."""

    name = "rules"
    model = f"{RULES_VERSION} (deterministic rule-based describer standing in for an LLM; no language model)"

    def query(self, q: Query) -> Answer:
        t0 = time.perf_counter()
        text = describe(q.situation)
        return Answer(text=text, ok=True, attempts=1, latency_s=time.perf_counter() - t0)


class RateLimiter:
    """At most ``rate_per_s`` request starts per second across threads (even spacing: each
    start waits until 1/rate after the previous one). ``rate_per_s <= 0`` disables it."""

    def __init__(self, rate_per_s: float, clock=time.monotonic, sleep=time.sleep):
        self.interval_s = 1.0 / rate_per_s if rate_per_s > 0 else 0.0
        self._next_s = 0.0
        self._lock = threading.Lock()
        self._clock, self._sleep = clock, sleep

    def wait(self) -> None:
        if self.interval_s <= 0:
            return
        with self._lock:
            now = self._clock()
            start = max(now, self._next_s)
            self._next_s = start + self.interval_s
        if start > now:
            self._sleep(start - now)


class _Retryable(Exception):
    """A failure worth another attempt (timeout, connection error, 429, 5xx, bad body)."""

    def __init__(self, msg: str, retry_after_s: float | None = None):
        super().__init__(msg)
        self.retry_after_s = retry_after_s


class _Fatal(Exception):
    """A failure another attempt will not fix (400, 401, 403, 404, ...)."""


# Statuses worth retrying: request timeout, conflict, too many requests, and server errors.
_RETRY_STATUS = {408, 409, 429} | set(range(500, 600))


@dataclass
class OpenAIBackend:
    """Chat-completions client.

    base_url: e.g. ``https://api.openai.com/v1`` or ``http://127.0.0.1:11434/v1`` (Ollama);
      requests go to ``{base_url}/chat/completions``.
    api_key_env: name of the environment variable holding the key; unset or empty -> no
      Authorization header (local servers need none).
    timeout_s: wall-clock limit of one attempt, connect to last byte (paper: 3.0 s).
    max_retries: further attempts after the first; backoff_s * 2**i between them (capped at
      backoff_max_s), or the server's Retry-After when it sends one (capped the same).
    rate_per_s: request starts per second, shared by all threads using this client.
    """

    base_url: str = "https://api.openai.com/v1"
    model: str = "gpt-4o-2024-08-06"
    api_key_env: str = "OPENAI_API_KEY"
    temperature: float = 0.2
    max_tokens: int = 96
    timeout_s: float = 3.0
    max_retries: int = 3
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    rate_per_s: float = 5.0
    system_prompt: str = ""
    name: str = field(default="openai", init=False)

    def __post_init__(self):
        u = urllib.parse.urlsplit(self.base_url.rstrip("/"))
        if u.scheme not in ("http", "https") or not u.hostname:
            raise ValueError(f"base_url must be http(s)://host[:port][/path], got {self.base_url!r}")
        self._scheme, self._host, self._port = u.scheme, u.hostname, u.port
        self._path = (u.path or "") + "/chat/completions"
        self._limiter = RateLimiter(self.rate_per_s)

    # -- one HTTP attempt ------------------------------------------------------------------
    def _headers(self) -> dict[str, str]:
        h = {"Content-Type": "application/json", "Accept": "application/json"}
        key = os.environ.get(self.api_key_env, "") if self.api_key_env else ""
        if key:
            h["Authorization"] = f"Bearer {key}"
        return h

    def _body(self, prompt: str) -> bytes:
        messages = [{"role": "system", "content": self.system_prompt}] if self.system_prompt else []
        messages.append({"role": "user", "content": prompt})
        return json.dumps(
            {
                "model": self.model,
                "messages": messages,
                "temperature": self.temperature,
                "max_tokens": self.max_tokens,
            }
        ).encode("utf-8")

    def _attempt(self, prompt: str) -> str:
        """One POST; returns the message text or raises _Retryable / _Fatal."""
        deadline = time.monotonic() + self.timeout_s
        cls = http.client.HTTPSConnection if self._scheme == "https" else http.client.HTTPConnection
        kwargs = {"context": ssl.create_default_context()} if self._scheme == "https" else {}
        conn = cls(self._host, self._port, timeout=self.timeout_s, **kwargs)
        try:
            conn.request("POST", self._path, body=self._body(prompt), headers=self._headers())
            if conn.sock is not None:  # the socket timeout is per operation: keep the total
                conn.sock.settimeout(max(deadline - time.monotonic(), 1e-3))
            resp = conn.getresponse()
            chunks = []
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise _Retryable(f"timeout after {self.timeout_s:.1f} s (reading body)")
                if conn.sock is not None:
                    conn.sock.settimeout(left)
                chunk = resp.read1(65536) if hasattr(resp, "read1") else resp.read(65536)
                if not chunk:
                    break
                chunks.append(chunk)
            raw = b"".join(chunks)
        except (TimeoutError, socket.timeout):
            raise _Retryable(f"timeout after {self.timeout_s:.1f} s") from None
        except (ConnectionError, http.client.HTTPException, OSError) as e:
            raise _Retryable(f"connection error: {type(e).__name__}: {e}") from None
        finally:
            conn.close()

        if resp.status != 200:
            snippet = raw[:200].decode("utf-8", "replace")
            msg = f"HTTP {resp.status}: {snippet}"
            if resp.status in _RETRY_STATUS:
                retry_after = resp.getheader("Retry-After")
                try:
                    ra = float(retry_after) if retry_after is not None else None
                except ValueError:
                    ra = None
                raise _Retryable(msg, ra)
            raise _Fatal(msg)
        try:
            data = json.loads(raw)
            text = data["choices"][0]["message"]["content"]
            if not isinstance(text, str):
                raise TypeError("content is not a string")
        except (ValueError, KeyError, IndexError, TypeError) as e:
            raise _Retryable(f"malformed response: {type(e).__name__}: {e}") from None
        return text.strip()

    # -- public --------------------------------------------------------------------------------
    def query(self, q: Query | str) -> Answer:
        """Ask once, retrying retryable failures; never raises for a failed call."""
        prompt = q if isinstance(q, str) else q.prompt
        t0 = time.perf_counter()
        error = ""
        attempts = 0
        for i in range(self.max_retries + 1):
            self._limiter.wait()
            attempts += 1
            try:
                text = self._attempt(prompt)
                return Answer(text, True, "", attempts, time.perf_counter() - t0)
            except _Fatal as e:
                error = str(e)
                break
            except _Retryable as e:
                error = str(e)
                if i == self.max_retries:
                    break
                wait = self.backoff_s * (2.0**i)
                if e.retry_after_s is not None:
                    wait = max(wait, e.retry_after_s)
                time.sleep(min(wait, self.backoff_max_s))
        return Answer("", False, error, attempts, time.perf_counter() - t0)


def make_backend(name: str, **kwargs) -> Backend:
    """``"rules"`` or ``"openai"`` (kwargs go to ``OpenAIBackend``; None values are dropped)."""
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    if name == "rules":
        return RulesBackend()
    if name == "openai":
        return OpenAIBackend(**kwargs)
    raise ValueError(f"unknown backend {name!r}: expected 'rules' or 'openai'")

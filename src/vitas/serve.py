"""``vitas serve BUNDLE``: serve a policy bundle to one robot over WebSocket + msgpack.

  vitas serve bundles/insertion                                   # ws://127.0.0.1:8765
  vitas serve bundles/insertion --port 9000 --num-inference-steps 8
  vitas serve bundles/insertion --host 0.0.0.0 --token "$(python -c 'import secrets; print(secrets.token_urlsafe(32))')"

Security defaults: bound to 127.0.0.1 unless ``--host`` is given; a host that is not a loopback
address REQUIRES a token (``--token`` or the VITAS_SERVE_TOKEN environment variable, >= 16
characters) and the server refuses to start without one. Every connection must first send a
"hello" (with the token when the server has one; compared in constant time; 5 wrong tokens close
the connection; no hello within 10 s closes it). One robot client at a time: a second client's
hello gets the error "busy" and its socket is closed. Malformed, oversized, wrong-shape,
wrong-dtype, non-finite or unauthenticated messages get an error reply and the server keeps
serving. No pickle anywhere; the traffic is not encrypted (tunnel it, e.g. ``ssh -L``, across
untrusted networks). The protocol: docs/robot.md, "Policy server protocol".
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import logging
import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Self

import torch
import tyro
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.protocol import State

from vitas import policy as bundles
from vitas.client import (
    DEFAULT_PORT,
    PROTOCOL,
    ProtocolError,
    decode_observation,
    encode_array,
    pack,
    unpack,
)
from vitas.config import check_int, parse_cli, run_command

PROG = "vitas serve"
TOKEN_ENV = "VITAS_SERVE_TOKEN"
MIN_TOKEN_LEN = 16
MAX_AUTH_FAILURES = 5
HARD_LIMIT_FACTOR = 4  # frames above factor * max_message_bytes close the socket (1009)
log = logging.getLogger("vitas.serve")


def is_loopback(host: str) -> bool:
    """True for 'localhost' and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: str | None) -> None:
    """ValueError unless binding ``host`` with ``token`` is allowed (see the module doc)."""
    if token is not None and len(token) < MIN_TOKEN_LEN:
        raise ValueError(f"the token has {len(token)} characters; use at least {MIN_TOKEN_LEN} "
                         "(e.g. python -c 'import secrets; print(secrets.token_urlsafe(32))')")
    if not is_loopback(host) and not token:
        raise ValueError(f"refusing to serve on non-local host {host!r} without a token; pass "
                         f"--token T (or set {TOKEN_ENV}), or serve on 127.0.0.1 and tunnel")


class PolicyServer:
    """The server of one loaded bundle policy (``vitas.policy.load``).

    ``run()`` serves until interrupted; ``start()`` serves from a background thread and returns
    the bound port (``port=0``: any free port), ``stop()`` ends it (tests, benchmarks).
    """

    def __init__(self, policy: bundles.BundlePolicy, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 token: str | None = None, auth_timeout: float = 10.0) -> None:
        check_bind(host, token)
        self.policy, self.host, self.port, self.token = policy, host, port, token
        self.auth_timeout = auth_timeout
        self.spec = policy.spec
        self.limit = self.spec.max_message_bytes
        self._holder: ServerConnection | None = None
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="vitas-policy")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self.requests = 0  # act requests answered with an action

    # -- one connection ---------------------------------------------------------------------
    async def _send(self, ws: ServerConnection, msg: dict[str, Any]) -> None:
        await ws.send(pack(msg))

    async def _error(self, ws: ServerConnection, code: str, message: str, rid: Any = None) -> None:
        await self._send(ws, {"type": "error", "code": code, "message": message, "id": rid})

    async def _handler(self, ws: ServerConnection) -> None:
        authed, failures = False, 0
        loop = asyncio.get_running_loop()
        try:
            while True:
                try:
                    frame = await (ws.recv() if authed else asyncio.wait_for(ws.recv(), self.auth_timeout))
                except TimeoutError:
                    await self._error(ws, "not_authenticated", f"no hello within {self.auth_timeout:g} s")
                    await ws.close(1008, "no hello")
                    return
                rid = None
                try:
                    msg = unpack(frame, self.limit)
                    rid = msg.get("id")
                    if not (rid is None or isinstance(rid, (int, str))):
                        rid = None
                    kind = msg.get("type")
                    if kind == "hello":
                        if msg.get("protocol", PROTOCOL) != PROTOCOL:
                            raise ProtocolError("protocol", f"protocol {msg.get('protocol')!r}; this server speaks {PROTOCOL}")
                        if self.token is not None:
                            tok = msg.get("token")
                            if not isinstance(tok, str) or not hmac.compare_digest(
                                    tok.encode("utf-8", "replace"), self.token.encode()):
                                failures += 1
                                if failures >= MAX_AUTH_FAILURES:
                                    await self._error(ws, "unauthorized", "bad token; closing", rid)
                                    await ws.close(1008, "unauthorized")
                                    return
                                raise ProtocolError("unauthorized", "absent or wrong token")
                        if (self._holder is not None and self._holder is not ws
                                and self._holder.state is State.OPEN):  # a closing holder is gone
                            await self._error(ws, "busy", "another robot client is connected; one at a time", rid)
                            await ws.close(1013, "busy")
                            return
                        self._holder, authed = ws, True
                        await loop.run_in_executor(self._pool, self.policy.reset)
                        await self._send(ws, {"type": "hello", "id": rid, "protocol": PROTOCOL,
                                              "spec": self.spec.to_dict()})
                    elif kind not in ("spec", "reset", "act"):
                        raise ProtocolError("bad_type", f"unknown message type {kind!r}; allowed: "
                                                        "hello, spec, reset, act")
                    elif not authed:
                        raise ProtocolError("not_authenticated", "send a hello (with the token) first")
                    elif kind == "spec":
                        await self._send(ws, {"type": "spec", "id": rid, "spec": self.spec.to_dict()})
                    elif kind == "reset":
                        seed = msg.get("seed")
                        if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)
                                                 or not 0 <= seed < 2**63):
                            raise ProtocolError("bad_field", f"seed must be an int in [0, 2^63), got {seed!r}")
                        await loop.run_in_executor(self._pool, self.policy.reset, seed)
                        await self._send(ws, {"type": "reset", "id": rid})
                    else:  # act
                        if "obs" not in msg:
                            raise ProtocolError("missing_field", "an act message needs 'obs'")
                        obs = decode_observation(msg["obs"], self.spec)
                        t0 = time.perf_counter()
                        try:
                            action = await loop.run_in_executor(self._pool, self.policy.act, obs)
                        except Exception as e:
                            log.exception("policy.act failed")
                            raise ProtocolError("internal", f"the policy failed: {type(e).__name__}: {e}") from e
                        ms = (time.perf_counter() - t0) * 1e3
                        self.requests += 1
                        await self._send(ws, {"type": "action", "id": rid, "action": encode_array(action),
                                              "inference_ms": ms})
                except ProtocolError as e:
                    await self._error(ws, e.code, e.message, rid)
        except ConnectionClosed:
            pass
        finally:
            if self._holder is ws:
                self._holder = None

    # -- serving ----------------------------------------------------------------------------
    async def _serve(self, ready: threading.Event | None = None) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        async with serve(self._handler, self.host, self.port, compression=None,
                         max_size=HARD_LIMIT_FACTOR * self.limit, max_queue=4) as server:
            self.port = server.sockets[0].getsockname()[1] if self.port == 0 else self.port
            if ready is not None:
                ready.set()
            else:
                print(f"{PROG}: {self.spec.kind} ({self.spec.method}) on ws://{self.host}:{self.port}"
                      f"{' (token required)' if self.token else ''}", file=sys.stderr, flush=True)
            await self._stop.wait()

    def run(self) -> None:
        """Serve until interrupted (Ctrl-C)."""
        try:
            asyncio.run(self._serve())
        finally:
            self._pool.shutdown(wait=False)

    def start(self) -> int:
        """Serve from a daemon thread; returns the bound port."""
        ready = threading.Event()
        errors: list[BaseException] = []

        def target() -> None:
            try:
                asyncio.run(self._serve(ready))
            except BaseException as e:  # noqa: BLE001 - surfaced by start()
                errors.append(e)
                ready.set()

        self._thread = threading.Thread(target=target, name="vitas-serve", daemon=True)
        self._thread.start()
        ready.wait(30)
        if errors:
            raise errors[0]
        return self.port

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(30)
        self._pool.shutdown(wait=True)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass
class ServeConfig:
    """Serve a policy bundle over WebSocket + msgpack (docs/robot.md)."""

    bundle: Annotated[str, tyro.conf.Positional]
    """bundle folder (``vitas export RUN --out BUNDLE``)"""
    host: str = "127.0.0.1"
    """address to bind; anything but a loopback address needs --token"""
    port: int = DEFAULT_PORT
    """TCP port"""
    token: str | None = None
    """shared secret clients send in their hello (>= 16 characters; default: $VITAS_SERVE_TOKEN)"""
    seed: int = 0
    """seed of the sampler (Diffusion Policy); a client's reset can re-seed it"""
    inference: Literal["ddim", "ddpm"] | None = None
    """sampler (default: the bundle's)"""
    num_inference_steps: int | None = None
    """DDIM denoising steps (default: the bundle's)"""
    device: str = "cpu"
    """torch device: cpu, cuda, cuda:N, mps"""
    runtime: Literal["auto", "onnx", "trace", "eager"] = "auto"
    """what runs the Diffusion Policy's U-Net step: ONNX Runtime (CPU; the fastest at batch 1),
    a TorchScript trace, or eager PyTorch; auto = onnx on a CPU, else trace"""
    torch_threads: int = 1
    """torch CPU threads (batch-1 inference gains little from more; 0 = torch default)"""

    def __post_init__(self) -> None:
        check_int("port", self.port, lo=0, hi=65535)
        check_int("torch_threads", self.torch_threads, lo=0)
        if self.num_inference_steps is not None:
            check_int("num_inference_steps", self.num_inference_steps, lo=1)
        if self.token is None:
            self.token = os.environ.get(TOKEN_ENV) or None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        cfg = parse_cli(ServeConfig, argv, prog=PROG, description=__doc__.split("\n")[0])
        check_bind(cfg.host, cfg.token)  # before loading anything
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        pol = bundles.load(cfg.bundle, device=cfg.device, seed=cfg.seed, inference=cfg.inference,
                           num_inference_steps=cfg.num_inference_steps, runtime=cfg.runtime)
        secs = pol.warm_up()  # the first robot request must not pay for compiling the sampler
        used = getattr(getattr(pol, "policy", None), "last_sampler_runtime", None)
        print(f"{PROG}: {pol.kind} policy warmed up in {secs:.2f} s"
              + (f" (sampler runtime: {used})" if used else ""), file=sys.stderr, flush=True)
        PolicyServer(pol, cfg.host, cfg.port, cfg.token).run()
        return 0

    return run_command(PROG, body)


if __name__ == "__main__":
    raise SystemExit(main())

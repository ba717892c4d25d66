"""The policy server's wire protocol (shared with ``vitas.serve``) and ``PolicyClient``.

  from vitas.client import PolicyClient
  with PolicyClient("127.0.0.1", 8765, token=None) as pc:
      spec = pc.spec()                       # the served observation spec (PolicySpec)
      obs = pc.example_observation()         # a valid all-zero observation of that spec
      chunk = pc.act(obs)                    # float32 [n_action_steps, action_dim]
      pc.reset(seed=0)                       # new episode: history cleared, sampler re-seeded

WebSocket, one binary frame per message, each a msgpack map with a ``"type"`` field; arrays are
maps ``{"dtype", "shape", "data"}`` (raw little-endian C-order bytes), images may instead be
``{"jpeg": bytes}``. No pickle anywhere. The full protocol (message types, fields, byte
layouts, error codes) is in docs/robot.md, section "Policy server protocol". This module needs
only numpy, msgpack and websockets (no torch): a robot-side process can import it alone.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from typing import Any, Self

import msgpack
import numpy as np
from websockets.sync.client import connect

PROTOCOL = 1
DEFAULT_PORT = 8765
DTYPES = ("uint8", "float32")  # the only array dtypes on the wire (observations and actions)
IMAGE_KEYS_PREFIX = "rgb"  # observation keys starting with this are camera images (uint8 HxWx3)

# error codes of {"type": "error", "code": ...} replies (docs/robot.md lists them with meanings)
ERROR_CODES = (
    "bad_frame",          # not a binary frame, not msgpack, or not a map
    "too_large",          # frame longer than the spec's max_message_bytes
    "bad_type",           # "type" missing or unknown
    "missing_field",      # a required field (or observation key) is absent
    "bad_field",          # a field has the wrong kind of value (e.g. seed not an int)
    "bad_dtype",          # an array's dtype is not the spec's
    "bad_shape",          # an array's shape is not the spec's (or data length != shape)
    "non_finite",         # a float array holds NaN or +-inf
    "bad_image",          # JPEG bytes that do not decode to the spec's image
    "unauthorized",       # wrong or absent token (the server has one)
    "not_authenticated",  # a request before a successful "hello"
    "busy",               # another robot client holds the server (sent, then the socket closes)
    "protocol",           # unsupported protocol version
    "internal",           # the policy raised; the server keeps serving
)


class ProtocolError(ValueError):
    """A message breaks the protocol: ``code`` is one of ERROR_CODES, ``message`` says what."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code, self.message = code, message


class ServerError(RuntimeError):
    """The server answered a request with an error reply (``code``, ``message``)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"policy server error {code}: {message}")
        self.code, self.message = code, message


# ---------------------------------------------------------------------------------------------
# the served spec
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArraySpec:
    """One array on the wire: dtype name ('uint8' / 'float32') and shape (no batch dim)."""

    dtype: str
    shape: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"dtype": self.dtype, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ArraySpec:
        return cls(str(d["dtype"]), tuple(int(x) for x in d["shape"]))


@dataclass(frozen=True)
class PolicySpec:
    """What a served policy takes and returns, for ONE control step.

    ``obs``: key -> ArraySpec of one time step (rgb uint8 [H, W, 3]; tactile float32
    [P*C, Ht, Wt]; proprio float32 [D]); the policy keeps its own history of ``n_obs_steps``
    steps (the first observation after a reset is repeated). ``action``: the chunk returned by
    one ``act``, float32 [n_action_steps, action_dim] (PPO: [1, action_dim]).
    """

    kind: str
    method: str
    obs: dict[str, ArraySpec]
    action: ArraySpec
    n_obs_steps: int
    tactile_channels: int = 1
    max_message_bytes: int = 1 << 20
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind, "method": self.method,
            "obs": {k: v.to_dict() for k, v in self.obs.items()},
            "action": self.action.to_dict(), "n_obs_steps": self.n_obs_steps,
            "tactile_channels": self.tactile_channels,
            "max_message_bytes": self.max_message_bytes, "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicySpec:
        return cls(
            kind=str(d["kind"]), method=str(d["method"]),
            obs={str(k): ArraySpec.from_dict(v) for k, v in d["obs"].items()},
            action=ArraySpec.from_dict(d["action"]), n_obs_steps=int(d["n_obs_steps"]),
            tactile_channels=int(d.get("tactile_channels", 1)),
            max_message_bytes=int(d.get("max_message_bytes", 1 << 20)),
            extra=dict(d.get("extra", {})),
        )

    def example_observation(self) -> dict[str, np.ndarray]:
        """A valid all-zero observation of this spec (one control step)."""
        return {k: np.zeros(s.shape, dtype=s.dtype) for k, s in self.obs.items()}


# ---------------------------------------------------------------------------------------------
# encoding / decoding
# ---------------------------------------------------------------------------------------------
def encode_array(x: np.ndarray) -> dict[str, Any]:
    """``{"dtype", "shape", "data"}``: raw little-endian C-order bytes of ``x``."""
    x = np.asarray(x)
    if x.dtype.name not in DTYPES:
        raise ValueError(f"array dtype {x.dtype} cannot go on the wire; allowed: {DTYPES}")
    x = np.ascontiguousarray(x, dtype=x.dtype.newbyteorder("<"))
    return {"dtype": x.dtype.name, "shape": list(x.shape), "data": x.tobytes()}


def encode_jpeg(image: np.ndarray, quality: int = 95) -> dict[str, Any]:
    """``{"jpeg": bytes}`` of a uint8 [H, W, 3] RGB image (lossy: the policy sees the decode)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, np.uint8), "RGB").save(buf, format="JPEG", quality=quality)
    return {"jpeg": buf.getvalue()}


def _decode_jpeg(data: Any, spec: ArraySpec, key: str) -> np.ndarray:
    from PIL import Image

    if not isinstance(data, bytes):
        raise ProtocolError("bad_field", f"obs[{key!r}].jpeg must be bytes")
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format != "JPEG":
                raise ProtocolError("bad_image", f"obs[{key!r}].jpeg is {im.format}, not JPEG")
            w, h = im.size  # from the header, before decoding anything large
            if (h, w, 3) != spec.shape:
                raise ProtocolError("bad_shape", f"obs[{key!r}] JPEG is {h}x{w}, spec {list(spec.shape)}")
            arr = np.asarray(im.convert("RGB"), dtype=np.uint8)
    except ProtocolError:
        raise
    except Exception as e:  # PIL raises many types on garbage
        raise ProtocolError("bad_image", f"obs[{key!r}].jpeg does not decode: {e}") from e
    return arr


def decode_array(msg: Any, spec: ArraySpec, key: str) -> np.ndarray:
    """Validate and decode one wire array against ``spec``; ProtocolError naming ``key``."""
    if not isinstance(msg, dict):
        raise ProtocolError("bad_field", f"obs[{key!r}] must be a map {{dtype, shape, data}} or {{jpeg}}")
    if "jpeg" in msg:
        if spec.dtype != "uint8" or len(spec.shape) != 3 or spec.shape[-1] != 3:
            raise ProtocolError("bad_field", f"obs[{key!r}] is not an image; send raw data")
        return _decode_jpeg(msg["jpeg"], spec, key)
    for f in ("dtype", "shape", "data"):
        if f not in msg:
            raise ProtocolError("missing_field", f"obs[{key!r}] has no field {f!r}")
    dtype, shape, data = msg["dtype"], msg["shape"], msg["data"]
    if not isinstance(dtype, str) or dtype != spec.dtype:
        raise ProtocolError("bad_dtype", f"obs[{key!r}].dtype is {dtype!r}, spec {spec.dtype!r}")
    if (not isinstance(shape, (list, tuple)) or not all(isinstance(s, int) and not isinstance(s, bool)
                                                         for s in shape)):
        raise ProtocolError("bad_shape", f"obs[{key!r}].shape must be a list of ints, got {shape!r}")
    if tuple(shape) != spec.shape:
        raise ProtocolError("bad_shape", f"obs[{key!r}].shape is {list(shape)}, spec {list(spec.shape)}")
    if not isinstance(data, bytes):
        raise ProtocolError("bad_field", f"obs[{key!r}].data must be bytes (msgpack bin)")
    dt = np.dtype(spec.dtype).newbyteorder("<")
    n = math.prod(spec.shape) * dt.itemsize
    if len(data) != n:
        raise ProtocolError("bad_shape", f"obs[{key!r}].data has {len(data)} bytes, shape needs {n}")
    arr = np.frombuffer(data, dtype=dt).reshape(spec.shape).astype(spec.dtype)
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ProtocolError("non_finite", f"obs[{key!r}] holds NaN or infinite values")
    return arr


def decode_observation(obs: Any, spec: PolicySpec) -> dict[str, np.ndarray]:
    """The ``obs`` field of an "act" request -> {key: array} (extra keys are ignored)."""
    if not isinstance(obs, dict):
        raise ProtocolError("bad_field", "'obs' must be a map of observation key -> array")
    out = {}
    for k, s in spec.obs.items():
        if k not in obs:
            raise ProtocolError("missing_field", f"obs has no key {k!r} (needs {list(spec.obs)})")
        out[k] = decode_array(obs[k], s, k)
    return out


def pack(msg: dict[str, Any]) -> bytes:
    return msgpack.packb(msg, use_bin_type=True)


def unpack(frame: bytes, max_bytes: int) -> dict[str, Any]:
    """A frame -> its msgpack map (ProtocolError 'too_large' / 'bad_frame')."""
    if not isinstance(frame, (bytes, bytearray)):
        raise ProtocolError("bad_frame", "text frames are not accepted; send binary msgpack frames")
    if len(frame) > max_bytes:
        raise ProtocolError("too_large", f"frame of {len(frame)} bytes exceeds max_message_bytes={max_bytes}")
    try:
        msg = msgpack.unpackb(bytes(frame), raw=False, strict_map_key=True)
    except Exception as e:  # ExtraData, FormatError, StackError, UnicodeDecodeError, ...
        raise ProtocolError("bad_frame", f"not a msgpack message: {type(e).__name__}") from e
    if not isinstance(msg, dict):
        raise ProtocolError("bad_frame", f"a message must be a msgpack map, got {type(msg).__name__}")
    return msg


def _as_wire(x: Any, s: ArraySpec) -> dict[str, Any]:
    if isinstance(x, dict):  # already encoded (e.g. encode_jpeg)
        return x
    return encode_array(np.asarray(x).astype(s.dtype, copy=False))


# ---------------------------------------------------------------------------------------------
# the client
# ---------------------------------------------------------------------------------------------
class PolicyClient:
    """A robot-side client of ``vitas serve`` (blocking; one request in flight at a time).

    Connecting sends "hello" (with ``token`` when given) and reads the spec; a server that
    already serves another robot answers "busy" and ``ServerError`` (code 'busy') is raised.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None,
                 timeout: float = 30.0, jpeg: bool = False) -> None:
        self.jpeg = jpeg
        self._timeout = timeout
        self._next_id = 0
        self.last_reply: dict[str, Any] = {}  # the latest reply (e.g. its "inference_ms")
        self._ws = connect(f"ws://{host}:{port}", open_timeout=timeout, compression=None,
                           proxy=None, max_size=1 << 24, legacy=True)
        try:
            hello: dict[str, Any] = {"type": "hello", "protocol": PROTOCOL}
            if token is not None:
                hello["token"] = token
            reply = self._request(hello)
            self._spec = PolicySpec.from_dict(reply["spec"])
        except BaseException:
            self._ws.close()
            raise

    def _request(self, msg: dict[str, Any]) -> dict[str, Any]:
        self._next_id += 1
        msg = {**msg, "id": self._next_id}
        self._ws.send(pack(msg))
        reply = msgpack.unpackb(self._ws.recv(timeout=self._timeout), raw=False)
        if reply.get("type") == "error":
            raise ServerError(str(reply.get("code")), str(reply.get("message")))
        if reply.get("id") != self._next_id:
            raise ServerError("protocol", f"reply id {reply.get('id')!r} != request id {self._next_id}")
        self.last_reply = reply
        return reply

    def spec(self) -> PolicySpec:
        """The served observation / action spec (asked again from the server)."""
        self._spec = PolicySpec.from_dict(self._request({"type": "spec"})["spec"])
        return self._spec

    def example_observation(self) -> dict[str, np.ndarray]:
        """A valid all-zero observation of the served spec."""
        return self._spec.example_observation()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: the server clears the history (and re-seeds when ``seed``)."""
        self._request({"type": "reset"} if seed is None else {"type": "reset", "seed": int(seed)})

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        """One control step's observation -> the action chunk, float32 [n_action_steps, A]."""
        wire = {}
        for k, s in self._spec.obs.items():
            if k not in obs:
                raise ValueError(f"observation has no key {k!r} (needs {list(self._spec.obs)})")
            x = obs[k]
            if self.jpeg and k.startswith(IMAGE_KEYS_PREFIX) and not isinstance(x, dict):
                x = encode_jpeg(np.asarray(x))
            wire[k] = _as_wire(x, s)
        reply = self._request({"type": "act", "obs": wire})
        a = reply["action"]
        return np.frombuffer(a["data"], dtype=np.dtype(a["dtype"]).newbyteorder("<")).reshape(
            a["shape"]).astype(a["dtype"])

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

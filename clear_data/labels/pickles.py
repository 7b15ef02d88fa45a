"""Pickles the field's training code can load, written as a stream: one dict item at a time.

The GTRS/ZTRS label file is one pickled dict of ~103k tokens × 9 (K,) arrays (15 GB at K = 8192),
and WoTE's is ``np.save`` of a dict. ``pickle.dump`` would need the whole dict in memory, and
NumPy ≥ 2 pickles arrays as ``numpy._core.multiarray._reconstruct``, which the NumPy 1.x of a
NAVSIM environment (navsim pins 1.23) cannot import. So the protocol-3 opcodes are written here
directly — the sequence NumPy 1.x itself produces for an array (``ndarray.__reduce__`` with the
``numpy.core`` names), no memo — and a dict is opened, fed item by item, and closed. The bytes
depend only on the values, so the same labels give the same file.
"""

from __future__ import annotations

import struct
from typing import BinaryIO

import numpy as np

PROTO3 = b"\x80\x03"
STOP = b"."
_RECONSTRUCT = np.zeros(1).__reduce__()[0]  # numpy._core.multiarray._reconstruct (NumPy 2) / numpy.core… (1.x)
_NAMES = ((_RECONSTRUCT, "numpy.core.multiarray", "_reconstruct"),  # the names NumPy 1.x reads back; NumPy 2 maps them
          (np.ndarray, "numpy", "ndarray"), (np.dtype, "numpy", "dtype"))


def _global(obj) -> bytes:
    for target, module, name in _NAMES:
        if obj is target:
            return b"c" + module.encode() + b"\n" + name.encode() + b"\n"
    raise TypeError(f"pickles: no global name for {obj!r}")


def _int(value: int) -> bytes:
    if 0 <= value < 256:
        return b"K" + bytes([value])
    if 0 <= value < 65536:
        return b"M" + struct.pack("<H", value)
    if -(2 ** 31) <= value < 2 ** 31:
        return b"J" + struct.pack("<i", value)
    raise ValueError(f"pickles: integer {value} out of range")


def encode(obj) -> bytes:
    """Protocol-3 opcodes that push ``obj`` (None, bool, int, float, str, bytes, tuple, list, dict, ndarray, dtype)."""
    out: list[bytes] = []
    _encode(obj, out)
    return b"".join(out)


def _encode(obj, out: list[bytes]) -> None:
    if obj is None:
        out.append(b"N")
    elif obj is True or obj is False:
        out.append(b"\x88" if obj else b"\x89")
    elif any(obj is target for target, _, _ in _NAMES):
        out.append(_global(obj))
    elif isinstance(obj, (np.ndarray, np.dtype)):
        if isinstance(obj, np.ndarray) and not obj.flags.c_contiguous:
            obj = np.ascontiguousarray(obj)
        function, args, state = obj.__reduce__()
        out.append(_global(function))
        _encode(args, out)
        out.append(b"R")  # REDUCE
        _encode(state, out)
        out.append(b"b")  # BUILD
    elif isinstance(obj, int):
        out.append(_int(obj))
    elif isinstance(obj, float):
        out.append(b"G" + struct.pack(">d", obj))
    elif isinstance(obj, str):
        data = obj.encode("utf-8")
        out.append(b"X" + struct.pack("<I", len(data)) + data)
    elif isinstance(obj, bytes):
        out.append((b"C" + bytes([len(obj)]) if len(obj) < 256 else b"B" + struct.pack("<I", len(obj))) + obj)
    elif isinstance(obj, tuple):
        if len(obj) <= 3:
            for item in obj:
                _encode(item, out)
            out.append((b")", b"\x85", b"\x86", b"\x87")[len(obj)])
        else:
            out.append(b"(")
            for item in obj:
                _encode(item, out)
            out.append(b"t")
    elif isinstance(obj, list):
        out.append(b"]")
        for item in obj:
            _encode(item, out)
            out.append(b"a")  # APPEND
    elif isinstance(obj, dict):
        out.append(b"}")
        for key, value in obj.items():
            _encode(key, out)
            _encode(value, out)
            out.append(b"s")  # SETITEM
    else:
        raise TypeError(f"pickles: cannot encode {type(obj).__name__}")


class DictStream:
    """A pickled dict written item by item: ``open`` → ``add(key, value)``… → ``close``.

    ``prefix`` / ``suffix``: opcodes around the dict (default: the dict is the pickled object);
    :func:`npy_object_prefix` wraps it as ``np.save`` wraps a dict in a 0-d object array.
    """

    def __init__(self, file: BinaryIO, prefix: bytes = PROTO3, suffix: bytes = STOP):
        self.file, self.suffix, self.items = file, suffix, 0
        file.write(prefix + b"}")

    def add(self, key, value) -> None:
        self.file.write(encode(key) + encode(value) + b"s")
        self.items += 1

    def close(self) -> None:
        self.file.write(self.suffix)


def npy_object_header() -> bytes:
    """The ``.npy`` header of a 0-d object array (what ``np.save(path, a_dict, allow_pickle=True)`` writes)."""
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "|O", "fortran_order": False, "shape": ()})
    return buffer.getvalue()


def npy_object_prefix() -> tuple[bytes, bytes]:
    """(prefix, suffix) of a streamed dict inside a 0-d object array, as ``np.save`` pickles it.

    The array's reduction is ``_reconstruct(ndarray, (0,), b'b')`` then the state ``(1, (), dtype('O'),
    False, [the dict])``: the dict is the one item of the last list, so the stream stops after
    ``EMPTY_LIST`` and, once the dict is done, appends it, closes the state tuple and builds.
    """
    holder = np.empty((), dtype=object)
    function, args, state = holder.__reduce__()
    head = [PROTO3, _global(function), encode(args), b"R", b"("]
    for item in state[:4]:
        head.append(encode(item))
    head.append(b"]")
    return npy_object_header() + b"".join(head), b"a" + b"t" + b"b" + STOP

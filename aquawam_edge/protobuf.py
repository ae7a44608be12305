"""The few protobuf primitives the runtime needs to read and cut ONNX files without the `onnx` package."""

from __future__ import annotations

_MAX_VARINT_BYTES = 10  # a 64-bit varint; a longer run of continuation bits is not protobuf


def read_varint(buf, i: int) -> tuple[int, int]:
    """(value, next index) of the base-128 varint at ``buf[i]``; ValueError if it runs off the end."""
    shift = value = 0
    end = min(len(buf), i + _MAX_VARINT_BYTES)
    while i < end:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7
    if end == len(buf):
        raise ValueError(f"truncated: a varint runs past the end ({len(buf)} bytes)")
    raise ValueError(f"malformed: a varint at byte {i - _MAX_VARINT_BYTES} is longer than {_MAX_VARINT_BYTES} bytes")


def write_varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def fields(buf):
    """(field number, wire type, value, raw bytes of the whole field) of one message; varints as
    ints, the other wire types as slices of ``buf``. ValueError on a field that runs off the end
    (a truncated file) or a wire type protobuf 3 does not write."""
    i = 0
    while i < len(buf):
        start = i
        key, i = read_varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = read_varint(buf, i)
        else:
            if wire == 2:
                n, i = read_varint(buf, i)
            elif wire in (1, 5):
                n = 8 if wire == 1 else 4
            else:
                raise ValueError(f"unsupported protobuf wire type {wire} (field {number} at byte {start})")
            if i + n > len(buf):
                raise ValueError(f"truncated: field {number} at byte {start} needs {n} bytes, "
                                 f"{len(buf) - i} left")
            value, i = buf[i:i + n], i + n
        yield number, wire, value, buf[start:i]

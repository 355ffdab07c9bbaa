"""The socketcand protocol as python-can's ``socketcand`` client speaks it: messages and frame lines.

Only the part the hub serves: ``< hi >``, ``< open CHANNEL >``, ``< rawmode >``, ``< send ID LEN B0
B1 ... >`` from a client and ``< frame ID SECONDS.USECONDS DATAHEX >`` to it, ``< echo >``. A 3-digit
ID is standard and any other length extended, as python-can's client reads frames. Parsing is
by table lookup (every 1- and 2-digit hex token to its value), written by hand because it runs
for every frame every participant sends.
"""

from __future__ import annotations

import itertools
import re
from typing import Final

STD_ID_MAX: Final = 0x7FF
EXT_ID_MAX: Final = 0x1FFFFFFF
MAX_DATA: Final = 8
#: Longest ``< ... >`` message accepted from a client; the longest valid one is about 45 bytes.
MAX_MESSAGE: Final = 512

Frame = tuple[int, bool, bytes]  #: (id, extended, data)

HEX_DIGITS: Final = b"0123456789abcdefABCDEF"
#: Every 1- or 2-digit hex token, in any letter case, to its value: parses and validates in one lookup.
BYTE_TOKENS: Final[dict[bytes, int]] = {
    token: int(token, 16)
    for token in (bytes(chars) for n in (1, 2) for chars in itertools.product(HEX_DIGITS, repeat=n))
}

FRAME_STD: Final = b"< frame %03X %d.%06d %s >"
FRAME_EXT: Final = b"< frame %08X %d.%06d %s >"
HI: Final = b"< hi >"
OK: Final = b"< ok >"
ECHO: Final = b"< echo >"


def parse_send(tokens: list[bytes]) -> Frame | str:
    """``send ID LEN B0 B1 ...`` to (id, extended, data), or the reason it is malformed.

    A 3-digit ID is standard and any other length extended, as python-can's client reads frames (real
    socketcand takes only 8 digits as extended); LEN and the bytes are hex, 1 or 2 digits each.
    """
    if len(tokens) < 3:
        return "send: too few fields"
    id_token = tokens[1]
    if len(id_token) > 8 or id_token.translate(None, HEX_DIGITS):
        return "send: bad id"
    arb_id = int(id_token, 16)
    is_ext = len(id_token) != 3
    if arb_id > (EXT_ID_MAX if is_ext else STD_ID_MAX):
        return "send: id out of range"
    length = BYTE_TOKENS.get(tokens[2])
    if length is None or length > MAX_DATA:
        return "send: bad length"
    if len(tokens) != 3 + length:
        return "send: length does not match the data bytes"
    try:
        data = bytes(map(BYTE_TOKENS.__getitem__, tokens[3:]))
    except KeyError:
        return "send: bad data byte"
    return arb_id, is_ext, data


#: One ``send`` in the form the clients on this bus write it: a 3-digit (standard) ID, a 1-digit length and
#: 2-digit data bytes each followed by a space (``< send 201 8 0f 00 e8 03 00 00 00 00 >``; with no data,
#: ``< send 080 0  >``). A str pattern, over a read decoded as latin-1: ASCII classes only, so nothing
#: outside ASCII ever matches, and the whitespace between messages is exactly what bytes.isspace accepts.
_SEND: Final = re.compile(r"< send ([0-7][0-9A-Fa-f]{2}) ([0-8]) ((?:[0-9A-Fa-f]{2} )*) ?>")
_SENDS_ONLY: Final = re.compile(r"(?:[ \t\n\r\x0b\x0c]*" + _SEND.pattern + r")+[ \t\n\r\x0b\x0c]*")


def parse_sends(read: bytes) -> list[Frame] | None:
    """A read that is nothing but complete, well-formed standard-ID sends: its frames as (id, extended, data), in order.

    None for anything else (another command, an extended ID, 1-digit bytes, a message split across reads,
    any error): the caller parses that message by message with :func:`parse_send`, which accepts whatever
    this accepts, with the same result, and names the reason for what it rejects. Every cycle's write of
    the master is this case: two regular-expression passes in C instead of a split, a table lookup per
    token and a Python call per message (written by hand because it runs for every frame on the bus).
    """
    text = read.decode("latin-1")
    if _SENDS_ONLY.fullmatch(text) is None:
        return None
    frames = []
    for ident, length, data in _SEND.findall(text):
        payload = bytes.fromhex(data)
        if len(payload) != int(length):
            return None
        frames.append((int(ident, 16), False, payload))
    return frames

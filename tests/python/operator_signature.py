"""An operator command signed and verified by an implementation we did not
write: the PyPI `cryptography` package's Ed25519 (OpenSSL), and the
message layout written here from the protocol's documents, not from our
code: the envelope (protocol/src/wire.rs: version 4, kind 6) and
postcard's wire format (https://postcard.jamesmunns.com/wire-format:
unsigned integers as LEB128 varints, a string as a varint length and its
bytes, an enum as its variant's index and then its fields (a u8 as its
byte), an Option as 0 or 1 and the value).
The signed bytes are the context string followed by the command's fields
but the signature, in order (protocol/src/operator_auth.rs).

    operator_signature.py sign SEED_HEX CRANE SEQ TIME_NS NAME ACTION
        ACTION: the variant's index (0 acknowledge, 1 enable, 2 disable), or
        INDEX:NODE_ID for the actions about a node (3 confirm a sensor,
        4 bring a drive inside the travel)
        prints the encoded, signed command as hex
    operator_signature.py verify PUBLIC_KEY_BASE64 PAYLOAD_HEX
        prints "valid NAME" or "invalid"
"""

import base64
import sys

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)

CONTEXT = b"rtg operator command, v1"
WIRE_VERSION = 5
# (StartTest, action 5, carries a whole test: not written or read here.)
# The actions with a node id (a u8) after their index.
ACTIONS_WITH_NODE = (3, 4)
KIND_OPERATOR = 6


def varint(n):
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def read_varint(data, i):
    n, shift = 0, 0
    while True:
        byte = data[i]
        i += 1
        n |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return n, i


def fields(crane, seq, time_ns, name, action):
    name = name.encode()
    index, _, node = str(action).partition(":")
    encoded = varint(int(index))
    if int(index) in ACTIONS_WITH_NODE:
        encoded += bytes([int(node)])
    return varint(crane) + varint(seq) + varint(time_ns) + varint(len(name)) + name + encoded


def sign(seed_hex, crane, seq, time_ns, name, action):
    key = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(seed_hex))
    body = fields(int(crane), int(seq), int(time_ns), name, action)
    signature = key.sign(CONTEXT + body)
    payload = bytes([WIRE_VERSION, KIND_OPERATOR]) + body + b"\x01" + varint(len(signature)) + signature
    public = key.public_key().public_bytes_raw()
    print(payload.hex(), base64.b64encode(public).decode())


def verify(public_b64, payload_hex):
    data = bytes.fromhex(payload_hex)
    assert data[0] == WIRE_VERSION and data[1] == KIND_OPERATOR, "not an operator command"
    i = 2
    for _ in range(3):  # crane, seq, time
        _, i = read_varint(data, i)
    length, i = read_varint(data, i)
    name = data[i : i + length].decode()
    i += length
    action, i = read_varint(data, i)
    if action in ACTIONS_WITH_NODE:
        i += 1  # its node id
    body_end = i
    if data[i] != 1:
        print("invalid")
        return
    length, i = read_varint(data, i + 1)
    signature = data[i : i + length]
    key = Ed25519PublicKey.from_public_bytes(base64.b64decode(public_b64))
    try:
        key.verify(signature, CONTEXT + data[2:body_end])
        print("valid", name)
    except InvalidSignature:
        print("invalid")


if __name__ == "__main__":
    if sys.argv[1] == "sign":
        sign(*sys.argv[2:8])
    else:
        verify(*sys.argv[2:4])

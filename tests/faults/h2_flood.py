#!/usr/bin/python3
"""HTTP/2 flood client for fault tests: rapid reset, CONTINUATION, open streams.

Frames are packed by hand and header blocks by `hpack` (Debian's python3-h2),
so it sends what no real client would, fast. It reads and discards what the
server sends, answers SETTINGS and PING, and notes any GOAWAY.

    h2_flood.py --target 127.0.0.1:PORT --attack rapid-reset --count 200000 --seconds 30

--attack (each bounded by --count and by --seconds, whichever comes first):
  rapid-reset   --count streams, each HEADERS (a gRPC POST) then RST_STREAM CANCEL
  continuation  --count CONTINUATION frames: without --reset all on one stream
                whose header block never ends; with --reset each stream's block
                is --per-stream CONTINUATIONs, ended, then the stream reset
  headers-only  --count streams opened with HEADERS and never ended

The flood follows the preface at once (the worst case for gRPC 1.51) unless
--wait-settings. "flood: sent ..." goes to stderr when it is out (the moment
to read the server's memory); it then stays connected --hold seconds, closes,
and prints one line on stdout: frames and streams queued, bytes the kernel
took, any GOAWAY (code, last stream, debug text), whether the peer closed
first, and the HEADERS, DATA and RST_STREAM (by code) the server sent.
Exit status 0; 2 when it cannot connect.
"""

import argparse
import ipaddress
import select
import socket
import struct
import sys
import time

import hpack

# Frame types and flags (RFC 9113 section 6).
DATA, HEADERS, RST_STREAM, SETTINGS, PING, GOAWAY, CONTINUATION = 0, 1, 3, 4, 6, 7, 9
END_STREAM, ACK, END_HEADERS = 0x1, 0x1, 0x4
CANCEL = 0x8
PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
ERROR_NAMES = {0: "NO_ERROR", 1: "PROTOCOL_ERROR", 2: "INTERNAL_ERROR", 3: "FLOW_CONTROL_ERROR",
               7: "REFUSED_STREAM", 8: "CANCEL", 11: "ENHANCE_YOUR_CALM"}


def frame(ftype, flags, stream_id, payload=b""):
    """One frame: 24-bit length, type, flags, 31-bit stream id, payload."""
    return struct.pack(">I", len(payload))[1:] + struct.pack(">BBI", ftype, flags, stream_id) + payload


def connect(target):
    if target.startswith("unix:"):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(target[5:])
    else:
        host, _, port = target.rpartition(":")
        host = host.strip("[]")
        # A flood tool: only ever this machine.
        if not ipaddress.ip_address(socket.gethostbyname(host) if host == "localhost"
                                    else host).is_loopback:
            raise SystemExit("h2_flood: --target must be a loopback address or unix:PATH")
        sock = socket.create_connection((host, int(port)))
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setblocking(False)
    return sock


class Flood:
    def __init__(self, args):
        self.args = args
        encoder = hpack.Encoder()
        request = [(":method", "POST"), (":scheme", "http"), (":path", args.path),
                   (":authority", "localhost"), ("content-type", args.content_type),
                   ("te", "trailers")]
        # The first block puts the headers in the server's HPACK table; every
        # later one is the same few bytes of indexed references.
        # (Its own encoder: the blocks below are never sent in that mode, so
        # the server's table must not be thought to hold them.)
        self.vary_encoder, self.request = hpack.Encoder(), request
        self.first_block = encoder.encode(request)
        self.block = encoder.encode(request)
        # CONTINUATION payload: literal headers, not indexed, of --pad-bytes each.
        # Never-indexed, so they leave the request headers in the table.
        pad = [hpack.NeverIndexedHeaderTuple("x-pad-%d" % i, "p" * args.pad_bytes)
               for i in range(args.pad_headers)]
        self.pad_block = encoder.encode(pad, huffman=False)
        if len(self.pad_block) > 16384:
            raise SystemExit("--pad-headers x --pad-bytes must fit a 16 KiB frame")
        self.next_id = 1
        self.streams = self.frames = 0  # streams opened, frames counted (see --count)
        self.sent_bytes = 0  # taken by the kernel
        self.out = bytearray(PREFACE + frame(SETTINGS, 0, 0))
        self.inbuf = bytearray()
        self.goaway = None  # (error code, last stream id, debug text)
        self.received = {}  # frame type -> count
        self.rst_codes = {}  # RST_STREAM error code -> count
        self.closed_by_peer = None  # why the connection ended early, if it did
        self.eof = False  # nothing more to read
        self.got_settings = False

    def header_block(self):
        if self.args.vary_content_type:
            # A literal, never indexed, different for every stream: gRPC
            # parses (and refuses) each one anew.
            return self.vary_encoder.encode(
                self.request[:4] + [hpack.NeverIndexedHeaderTuple(
                    "content-type", "%s%d" % (self.args.content_type, self.next_id))]
                + self.request[5:], huffman=False)
        block, self.first_block = self.first_block or self.block, None
        return block

    def unit(self):
        """Queues one unit of the attack; returns how many frames it counts."""
        a, out = self.args, self.out
        if a.attack == "continuation" and not a.reset and self.streams:
            out += frame(CONTINUATION, 0, 1, self.pad_block)  # stream 1's block never ends
            return 1
        sid = self.next_id
        self.next_id += 2
        self.streams += 1
        if a.attack != "continuation":
            out += frame(HEADERS, END_HEADERS, sid, self.header_block())
            counted = 1
        elif not a.reset:
            out += frame(HEADERS, 0, sid, self.header_block())  # no END_HEADERS
            return 0
        else:
            out += frame(HEADERS, 0, sid, self.header_block())
            counted = max(1, min(a.per_stream, a.count - self.frames))
            for i in range(counted):
                out += frame(CONTINUATION, END_HEADERS if i == counted - 1 else 0, sid,
                             self.pad_block)
        if a.attack != "headers-only":
            out += frame(RST_STREAM, 0, sid, struct.pack(">I", CANCEL))
        return counted

    def more(self, n):
        """Queues up to n more units, within --count."""
        while n > 0 and self.frames < self.args.count:
            self.frames += self.unit()
            n -= 1

    def done(self):
        return self.frames >= self.args.count and not self.out

    def read(self):
        """Reads what the server sent; answers SETTINGS and PING; notes GOAWAY."""
        try:
            data = self.sock.recv(1 << 20)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self.closed_by_peer, self.eof = self.closed_by_peer or str(e), True
            return
        if not data:
            self.closed_by_peer, self.eof = self.closed_by_peer or "EOF", True
            return
        buf = self.inbuf
        buf += data
        pos = 0
        while len(buf) - pos >= 9:
            length = int.from_bytes(buf[pos:pos + 3], "big")
            if len(buf) - pos < 9 + length:
                break
            ftype, flags = buf[pos + 3], buf[pos + 4]
            payload = bytes(buf[pos + 9:pos + 9 + length])
            pos += 9 + length
            self.received[ftype] = self.received.get(ftype, 0) + 1
            if ftype == SETTINGS and not flags & ACK:
                self.got_settings = True
                if not self.args.no_settings_ack:  # the server's limits apply once acked
                    self.out += frame(SETTINGS, ACK, 0)
            elif ftype == PING and not flags & ACK:
                self.out += frame(PING, ACK, 0, payload)
            elif ftype == RST_STREAM and length == 4:
                code = ERROR_NAMES.get(int.from_bytes(payload, "big"), payload.hex())
                self.rst_codes[code] = self.rst_codes.get(code, 0) + 1
            elif ftype == GOAWAY and self.goaway is None:
                last, code = struct.unpack(">II", payload[:8])
                self.goaway = (code, last & 0x7FFFFFFF, payload[8:100].decode("latin-1"))
        del buf[:pos]

    def write(self):
        try:
            n = self.sock.send(self.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self.closed_by_peer = self.closed_by_peer or str(e)
            self.out.clear()
            self.drain()  # what the server said before it closed (a GOAWAY?)
            return
        del self.out[:n]
        self.sent_bytes += n

    def drain(self):
        end = time.monotonic() + 0.5
        while time.monotonic() < end and not self.eof:
            if select.select([self.sock], [], [], 0.05)[0]:
                self.read()

    def pump(self, until, stop_when_sent):
        """Sends and reads until the deadline, the peer closes, or (maybe) all is sent."""
        while time.monotonic() < until and self.closed_by_peer is None:
            if len(self.out) < (1 << 16):
                self.more(2000)
            if stop_when_sent and self.done():
                return
            wanted = [self.sock] if self.out else []
            readable, writable, _ = select.select([self.sock], wanted, [], 0.05)
            if readable:
                self.read()
            if writable:
                self.write()

    def run(self):
        a = self.args
        start = time.monotonic()
        deadline = start + a.seconds
        self.sock = connect(a.target)
        # By default the flood follows the preface at once, before the
        # server's SETTINGS arrive (the worst case against gRPC 1.51);
        # --wait-settings first waits for them, as a real client would.
        if a.wait_settings:
            self.write()
            while not self.got_settings and self.closed_by_peer is None and (
                    time.monotonic() < min(deadline, start + 5)):
                if select.select([self.sock], [], [], 0.05)[0]:
                    self.read()
        self.pump(deadline, stop_when_sent=True)
        sent_at = time.monotonic()
        print("flood: sent %d frames on %d streams in %.1f s" % (self.frames, self.streams,
              sent_at - start), file=sys.stderr, flush=True)
        # Stay connected a while (the server drains its socket), then close.
        self.pump(min(deadline, sent_at + a.hold), stop_when_sent=False)
        self.sock.close()
        code = "none" if self.goaway is None else "%s(%d) last_stream=%d %r" % (
            ERROR_NAMES.get(self.goaway[0], "?"), self.goaway[0], self.goaway[1], self.goaway[2])
        got = " ".join("%s=%d" % (n, self.received.get(t, 0)) for n, t in
                       (("headers", HEADERS), ("data", DATA), ("rst", RST_STREAM)))
        got += "".join(" %s:%d" % kv for kv in sorted(self.rst_codes.items()))
        print("attack=%s frames=%d streams=%d bytes=%d seconds=%.1f goaway=%s peer_closed=%s "
              "received: %s" % (a.attack, self.frames, self.streams, self.sent_bytes,
                                sent_at - start, code, self.closed_by_peer or "no", got),
              flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--target", required=True, help="HOST:PORT (loopback) or unix:PATH")
    p.add_argument("--attack", required=True, choices=["rapid-reset", "continuation", "headers-only"])
    p.add_argument("--count", type=int, default=20000, help="streams, or CONTINUATION frames")
    p.add_argument("--seconds", type=float, default=30, help="time limit of the whole run")
    p.add_argument("--hold", type=float, default=2, help="seconds connected after the flood")
    p.add_argument("--path", default="/ccbeta.v1.Estimators/ListTables")
    p.add_argument("--content-type", default="application/grpc",
                   help="another value makes gRPC log a metadata error")
    p.add_argument("--vary-content-type", action="store_true",
                   help="append the stream id to --content-type (a new value every stream)")
    p.add_argument("--wait-settings", action="store_true",
                   help="wait for the server's SETTINGS before the flood")
    p.add_argument("--no-settings-ack", action="store_true",
                   help="never ack the server's SETTINGS (its stream limit never applies)")
    p.add_argument("--reset", action="store_true", help="continuation: end and reset each stream")
    p.add_argument("--per-stream", type=int, default=1, help="continuation --reset: frames a stream")
    p.add_argument("--pad-headers", type=int, default=1, help="headers in each CONTINUATION")
    p.add_argument("--pad-bytes", type=int, default=1000, help="bytes of each of those headers")
    args = p.parse_args()
    try:
        Flood(args).run()
    except OSError as e:
        print("flood: cannot connect to %s: %s" % (args.target, e), file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

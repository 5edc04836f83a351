"""The Python client against a real ccbetad process (Debian's python3)."""

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest

import grpc
import numpy

from ccbeta import CcbetaError, Client, ccbeta_rule, fixed_rule, rule
from ccbeta.v1 import ccbeta_pb2 as pb

CCBETAD = os.environ["CCBETAD"]
EXAMPLE = os.environ["CCBETA_PY_EXAMPLE"]
MAKE_CERTS = os.environ["MAKE_CERTS"]


class Daemon:
    def __init__(self, folder, extra_args=(), **client_options):
        self.target = "unix:" + os.path.join(folder, "sock")
        self.args = [CCBETAD, "--listen=" + self.target,
                     "--db=" + os.path.join(folder, "ccbeta.db"), "--commit_interval=2ms",
                     *extra_args]
        self.client_options = client_options
        self.process = None

    def start(self):
        self.process = subprocess.Popen(self.args, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            probe = Client(self.target, timeout=0.5, **self.client_options)  # a fresh channel
            try:
                probe.list_tables()
                return
            except CcbetaError:
                time.sleep(0.02)
            finally:
                probe.close()
        raise RuntimeError("ccbetad did not start")

    def kill(self):
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()

    def stop(self):
        self.process.send_signal(signal.SIGTERM)
        return self.process.wait(timeout=30)


class DelayingProxy:
    """A TCP listener on 127.0.0.1 that forwards each connection to a unix
    socket and holds back what the server sends first by `delay` seconds:
    the handshake of a slow link."""

    def __init__(self, upstream, delay):
        self.upstream, self.delay = upstream, delay
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(16)
        self.listener.settimeout(0.05)
        self.target = "127.0.0.1:%d" % self.listener.getsockname()[1]
        self.stopping = threading.Event()
        self.threads = [threading.Thread(target=self._accept)]
        self.threads[0].start()

    def _pump(self, source, sink, delay):
        if delay:
            time.sleep(delay)
        source.settimeout(0.05)
        while not self.stopping.is_set():
            try:
                data = source.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            if not data:
                break
            try:
                sink.sendall(data)
            except OSError:
                break
        for s in (source, sink):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def _accept(self):
        while not self.stopping.is_set():
            try:
                client, _ = self.listener.accept()
            except socket.timeout:
                continue
            server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            server.connect(self.upstream)
            for args in ((client, server, 0), (server, client, self.delay)):
                t = threading.Thread(target=self._pump, args=args)
                t.start()
                self.threads.append(t)

    def close(self):
        self.stopping.set()
        for t in self.threads:
            t.join()
        self.listener.close()


def temp_folder(test, prefix="ccbeta-py-"):
    """A new folder, removed with everything in it once `test` is done."""
    folder = tempfile.mkdtemp(prefix=prefix)
    test.addCleanup(shutil.rmtree, folder, ignore_errors=True)
    return folder


class ClientTest(unittest.TestCase):
    def setUp(self):
        self.folder = temp_folder(self)
        self.daemon = Daemon(self.folder)
        self.daemon.start()
        self.client = Client(self.daemon.target)

    def tearDown(self):
        self.client.close()
        if self.daemon.process.poll() is None:
            self.assertEqual(self.daemon.stop(), 0)

    def test_a_slow_handshake_is_waited_for(self):
        # grpc.min_reconnect_backoff_ms is the time one connection attempt
        # may take; at 100 ms, a handshake slower than that failed
        # UNAVAILABLE at once. The proxy holds the server's first bytes
        # back 500 ms.
        proxy = DelayingProxy(self.daemon.target[len("unix:"):], 0.5)
        slow = Client(proxy.target)
        try:
            self.assertEqual(slow.list_tables(), [])
        finally:
            slow.close()
            proxy.close()

    def test_create_stream_lookup(self):
        table = self.client.create_table("q", shape=[16, 4])
        self.assertEqual(table.entries, 64)
        self.assertAlmostEqual(table.rule.ccbeta.k, 0.9)
        results = []
        with self.client.update_stream("py/q", on_result=results.append) as stream:
            stream.add_batch("q", [5, 5], [0.5, 0.7])
            stream.drain(durable=True)
        self.assertEqual(len(results), 1)
        self.assertEqual(results[0].estimates[0], 0.5)  # the first update takes beta = 1
        self.assertAlmostEqual(results[0].betas[1], 1 / math.sqrt(1.9), places=12)
        entry = self.client.lookup("q", [5])[0]
        self.assertEqual(entry.count, 2)
        self.assertEqual(entry.estimate, results[0].estimates[1])
        self.assertEqual(len(list(self.client.scan("q"))), 64)

    def test_every_rule_by_name(self):
        table = self.client.create_table("meta", shape=[4], rule=rule("autostep", mu=0.02))
        self.assertAlmostEqual(table.rule.autostep.mu, 0.02)
        self.assertEqual(table.rule.autostep.tau, 1e4)  # defaults come back filled in
        results = []
        with self.client.update_stream("py/meta", on_result=results.append) as stream:
            stream.add_batch("meta", [1], [1.0])
            stream.drain(durable=True)
        self.assertAlmostEqual(results[0].betas[0], 0.1, places=12)  # the initial step
        self.client.create_table("persist", shape=[4], rule=rule("ccpersist"))
        with self.assertRaises(ValueError):
            rule("harmonic", b=2)
        with self.assertRaises(ValueError):
            rule("nosuch")
        with self.assertRaises(CcbetaError) as e:
            self.client.create_table("bad", shape=[4], rule=rule("harmonic", a=-1))
        self.assertEqual(e.exception.code, grpc.StatusCode.INVALID_ARGUMENT)

    def test_error_codes(self):
        with self.assertRaises(CcbetaError) as e:
            self.client.lookup("none", [1])
        self.assertEqual(e.exception.code, grpc.StatusCode.NOT_FOUND)
        with self.assertRaises(CcbetaError) as e:
            self.client.create_table("Bad Name", shape=[4])
        self.assertEqual(e.exception.code, grpc.StatusCode.INVALID_ARGUMENT)
        self.client.create_table("f", shape=[4], rule=fixed_rule(0.5))
        with self.assertRaises(CcbetaError) as e:
            self.client.create_table("f", shape=[5])
        self.assertEqual(e.exception.code, grpc.StatusCode.ALREADY_EXISTS)
        # A rejected batch in the middle of a pipelined stream: reported, and
        # the batches after it still applied, once each.
        results = []
        with self.client.update_stream("py/f", on_result=results.append) as stream:
            futures = [stream.add_batch("f", [1], [1.0]),
                       stream.add_batch("f", [2], [float("nan")]),
                       stream.add_batch("f", [3], [1.0]),
                       stream.add_batch("f", [9], [1.0]),
                       stream.add_batch("f", [3], [1.0])]
            # drain raises the first refusal (it returned normally before),
            # once: the next drain has nothing more to say.
            with self.assertRaises(CcbetaError) as e:
                stream.drain(durable=True)
            self.assertEqual(e.exception.code, grpc.StatusCode.INVALID_ARGUMENT)
            self.assertIn("and 1 more batches refused", e.exception.details)
            stream.drain(durable=True)
        self.assertEqual(list(futures[0].result().counts), [1])
        self.assertEqual(futures[1].exception().code, grpc.StatusCode.INVALID_ARGUMENT)
        self.assertEqual(futures[3].exception().code, grpc.StatusCode.OUT_OF_RANGE)
        self.assertEqual(list(futures[4].result().counts), [2])
        self.assertEqual(len(results), 5)
        errors = [r.error.code for r in results if r.error]
        self.assertEqual(errors, [grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.OUT_OF_RANGE])
        counts = [e.count for e in self.client.lookup("f", [0, 1, 2, 3])]
        self.assertEqual(counts, [0, 1, 0, 2])

    def test_stream_errors_raise_without_on_result(self):
        # Issue 19: a missing table and an infinite value went unnoticed:
        # drain(durable=True) returned normally.
        self.client.create_table("errs", shape=[4])
        with self.client.update_stream("py/errs") as stream:
            missing = stream.add("nope", 1, 1.0)
            with self.assertRaises(CcbetaError) as e:
                stream.drain(durable=True)
            self.assertEqual(e.exception.code, grpc.StatusCode.NOT_FOUND)
            self.assertEqual(missing.exception().code, grpc.StatusCode.NOT_FOUND)
            stream.add_batch("errs", [1], [float("inf")])
            with self.assertRaises(CcbetaError) as e:
                stream.drain(durable=True)
            self.assertEqual(e.exception.code, grpc.StatusCode.INVALID_ARGUMENT)
            self.assertEqual(list(stream.add("errs", 2, 0.5).result(timeout=30).counts), [1])
        # And at close, when drain never ran.
        stream = self.client.update_stream("py/errs2")
        stream.add("nope", 1, 1.0).exception(timeout=30)
        with self.assertRaises(CcbetaError) as e:
            stream.close()
        self.assertEqual(e.exception.code, grpc.StatusCode.NOT_FOUND)

    def test_bad_arguments_raise_at_the_call(self):
        # A float key killed the writer thread, and drain then said
        # DEADLINE_EXCEEDED; now the call says why, and the stream goes on.
        self.client.create_table("args", shape=[4])
        with self.client.update_stream("py/args") as stream:
            for key, kind in ((1.5, TypeError), (True, TypeError), ("1", TypeError),
                              (-1, ValueError), (2**64, ValueError)):
                with self.assertRaises(kind, msg=repr(key)):
                    stream.add("args", key, 1.0)
            with self.assertRaises(TypeError):
                stream.add_batch("args", [1], ["x"])
            with self.assertRaises(ValueError):
                stream.add_batch("args", [1, 2], [1.0])
            stream.add("args", 3, 1.0)
            stream.drain(durable=True)
        self.assertEqual(self.client.lookup("args", [3])[0].count, 1)
        with self.assertRaises(TypeError):
            self.client.lookup("args", [0.5])
        with self.assertRaises(ValueError) as e:
            rule("fixed")  # reached the server and failed there
        self.assertIn("fixed needs beta", str(e.exception))

    def test_a_dead_server_raises_instead_of_blocking_for_ever(self):
        # add_batch took 256 batches and then blocked for ever.
        with tempfile.TemporaryDirectory() as folder:
            with Client("unix:" + os.path.join(folder, "nobody")) as client:
                stream = client.update_stream("py/dead", max_retained=2, timeout=0.5)
                stream.add_batch("q", [1], [1.0])
                stream.add_batch("q", [2], [1.0])
                with self.assertRaises(CcbetaError) as e:
                    stream.add_batch("q", [3], [1.0])
                self.assertEqual(e.exception.code, grpc.StatusCode.DEADLINE_EXCEEDED)
                self.assertIn("is it up?", e.exception.details)
                stream.close()

    def test_a_dead_server_bounds_the_bytes_kept(self):
        with tempfile.TemporaryDirectory() as folder:
            with Client("unix:" + os.path.join(folder, "nobody")) as client:
                stream = client.update_stream("py/dead-bytes", max_retained_bytes=100,
                                              timeout=0.5)
                stream.add_batch("q", [0, 1, 2, 3, 0, 1], [1.0] * 6)  # 97 bytes
                self.assertEqual(stream.retained_bytes, 97)
                stream.add_batch("q", [2], [1.0])  # taken: under the bound before it
                self.assertEqual((stream.retained, stream.retained_bytes), (2, 114))
                with self.assertRaises(CcbetaError) as e:
                    stream.add("q", 3, 1.0)
                self.assertEqual(e.exception.code, grpc.StatusCode.DEADLINE_EXCEEDED)
                self.assertIn("2 batches (114 bytes) have waited 0.5 s for the server to make "
                              "them durable (max_retained 256, max_retained_bytes 100)",
                              e.exception.details)
                stream.close(raise_errors=False)
                with self.assertRaises(ValueError):
                    client.update_stream("py/bad", max_retained_bytes=0)

    def test_the_client_is_a_context_manager_and_documented(self):
        import ccbeta
        with Client(self.daemon.target) as client:
            info = client.server_info()
            self.assertRegex(info.version, r"^[0-9]+\.[0-9]+\.[0-9]+$")
        with self.assertRaises(ValueError):  # closed
            client.list_tables()
        # Closing the client closes its streams, which then refuse more.
        client = Client(self.daemon.target)
        stream = client.update_stream("py/closed")
        client.close()
        with self.assertRaisesRegex(CcbetaError, "closed"):
            stream.add("q", 0, 1.0)
        undocumented = [name for name in ccbeta.__all__ if not getattr(ccbeta, name).__doc__]
        for cls in (ccbeta.Client, ccbeta.Table, ccbeta.UpdateStream):
            undocumented += [f"{cls.__name__}.{n}" for n in dir(cls)
                             if not n.startswith("_") and callable(getattr(cls, n)) and
                             not getattr(cls, n).__doc__]
        self.assertEqual(undocumented, [])

    def test_reconnect_and_resume_exactly_once(self):
        self.client.create_table("r", shape=[100])
        sent = [0] * 100
        delivered = []
        done = threading.Event()

        def produce():
            with self.client.update_stream("py/r", on_result=delivered.append,
                                           max_backoff=0.2) as stream:
                for b in range(300):
                    keys = [(b * 7 + i) % 100 for i in range(10)]
                    for k in keys:
                        sent[k] += 1
                    stream.add_batch("r", keys, [float(b % 5)] * 10)
                    time.sleep(0.003)
                stream.drain(timeout=120, durable=True)
            done.set()

        producer = threading.Thread(target=produce)
        producer.start()
        kills = 0
        while not done.is_set() and kills < 4:
            time.sleep(0.15)
            if done.is_set():
                break
            self.daemon.kill()
            kills += 1
            self.daemon.start()
        producer.join(timeout=180)
        self.assertFalse(producer.is_alive())
        self.assertGreaterEqual(kills, 1)
        self.assertEqual(len(delivered), 300)  # each batch's result once
        self.assertEqual(sorted(r.batch_id for r in delivered), list(range(1, 301)))
        counts = [e.count for e in self.client.lookup("r", list(range(100)))]
        self.assertEqual(counts, sent)  # nothing lost, nothing applied twice
        self.assertEqual(self.client.get_table("r").total_updates, 3000)

    def test_table_apply_in_lockstep_across_a_restart(self):
        self.client.create_table("ls", shape=[8], rule=fixed_rule(0.5))
        with self.client.table("ls", producer_id="py/lockstep") as q:
            r = q.apply([3, 3], [4.0, 8.0])
            self.assertIsInstance(r.estimates, numpy.ndarray)
            self.assertEqual(r.estimates.dtype, numpy.float64)
            self.assertEqual(r.counts.dtype, numpy.uint64)
            self.assertEqual(r.estimates.tolist(), [2.0, 5.0])
            self.assertEqual(r.betas.tolist(), [0.5, 0.5])
            q.sync()
            self.daemon.kill()
            self.daemon.start()
            r = q.apply(numpy.array([3], dtype=numpy.uint32), numpy.array([1.0]))
            self.assertEqual((r.seq, r.estimates.tolist(), r.counts.tolist()), (2, [3.0], [3]))
            self.assertEqual(q.estimates([3, 0]).tolist(), [3.0, 0.0])
            with self.assertRaises(CcbetaError) as e:
                q.apply([8], [1.0])
            self.assertEqual(e.exception.code, grpc.StatusCode.OUT_OF_RANGE)
            self.assertEqual(q.apply([0], [2.0]).seq, 3)  # the refused one used no seq
        with self.assertRaisesRegex(ValueError, "needs a producer_id"):
            self.client.table("ls").apply([0], [1.0])
        with self.assertRaises(CcbetaError) as e:
            self.client.table("nope", producer_id="py/x").apply([0], [1.0])
        self.assertEqual(e.exception.code, grpc.StatusCode.NOT_FOUND)

    def test_numpy_inputs_are_checked(self):
        self.client.create_table("np", shape=[4])
        q = self.client.table("np")
        with self.assertRaisesRegex(TypeError, "numpy array of float64: keys are integers"):
            q.lookup(numpy.array([1.0]))
        with self.assertRaisesRegex(ValueError, "key at index 1 is -2"):
            q.lookup(numpy.array([1, -2]))
        with self.assertRaisesRegex(TypeError, "not a string"):
            q.lookup("12")
        with self.client.update_stream("py/np") as stream:
            with self.assertRaisesRegex(TypeError, "values are a numpy array of <U1"):
                stream.add_batch("np", numpy.array([1]), numpy.array(["x"]))
            stream.add_batch("np", numpy.arange(4, dtype=numpy.int64), numpy.ones(4)).result(30)
        self.assertEqual(q.estimates(numpy.arange(4)).tolist(), [1.0] * 4)

    def test_without_numpy_results_are_lists(self):
        self.client.create_table("nonp", shape=[2])
        script = ("import sys; sys.modules['numpy'] = None\n"
                  "from ccbeta import Client\n"
                  f"q = Client({self.daemon.target!r}).table('nonp', producer_id='py/nonp')\n"
                  "r = q.apply([1], [2.5])\n"
                  "print(type(r.estimates).__name__, r.estimates, r.counts, q.estimates([1, 0]))\n")
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                             timeout=60)
        self.assertEqual(out.stdout.strip(), "list [2.5] [1] [2.5, 0.0]", out.stderr)

    def test_watch_and_restore(self):
        self.client.create_table("wa", shape=[5000])  # a first state in two parts
        self.client.create_table("wb", shape=[5000])
        updates = self.client.watch("wa", min_interval_ms=10)
        self.assertEqual(len(next(updates)), 5000)
        with self.client.table("wa", producer_id="py/watch") as q:
            q.apply([42, 7], [1.0, 2.0])
            changed = next(updates)
            self.assertEqual([(e.key, e.estimate) for e in changed], [(7, 2.0), (42, 1.0)])
            q.apply(list(range(5000)), [float(k % 7) for k in range(5000)])
        updates.close()  # cancels the call
        entries = list(self.client.scan("wa"))
        self.assertEqual(self.client.restore("wb", entries), 5000)
        self.assertEqual(list(self.client.table("wb").scan()), entries)
        watched = self.client.watch("wb", keys=[1])
        self.assertEqual(len(next(watched)), 1)
        self.client.delete_table("wb")
        with self.assertRaises(CcbetaError) as e:
            next(watched)
        self.assertEqual(e.exception.code, grpc.StatusCode.NOT_FOUND)
        bad = pb.Entry(key=0, estimate=math.nan, rule_state=[0, 0, 0])
        with self.assertRaises(CcbetaError) as e:
            self.client.restore("wa", [bad])
        self.assertEqual(e.exception.code, grpc.StatusCode.INVALID_ARGUMENT)

    def test_a_batch_over_the_message_limit_is_refused_and_the_stream_goes_on(self):
        self.daemon.stop()
        self.daemon.args.append("--max_message_bytes=65536")
        self.daemon.start()
        self.client.create_table("big", shape=[8192])
        with self.client.update_stream("py/big") as stream:
            before = stream.add_batch("big", [0], [1.0])
            big = stream.add_batch("big", list(range(8192)), [1.0] * 8192)  # 128 KiB
            after = stream.add_batch("big", [1], [2.0])
            with self.assertRaisesRegex(CcbetaError, "a batch of 8192 pairs is larger than a "
                                        "message may be .*send it in parts"):
                big.result(30)
            self.assertEqual((before.result(30).seq, after.result(30).seq), (1, 2))
            with self.assertRaises(CcbetaError):
                stream.drain(durable=True)
        self.assertEqual(self.client.get_table("big").total_updates, 2)

    def test_a_size_error_blames_the_batch_over_the_limit(self):
        from ccbeta.client import _Frame, _oversized, _request_size
        frames = [_Frame(1, "q", [0], [1.0]), _Frame(2, "q", list(range(8192)), [0.5] * 8192),
                  _Frame(3, "q", [1, 2], [1.0, 2.0])]
        big = _request_size(frames[1])
        self.assertGreater(big, 65536)
        self.assertIs(_oversized(frames, f"Received message larger than max ({big} vs. 65536)"),
                      frames[1])  # not the older small one, still unanswered
        self.assertIs(_oversized(frames, "no sizes named"), frames[1])
        self.assertIsNone(_oversized([], "x"))

    def test_a_second_session_on_one_producer_id_ends_the_first(self):
        self.client.create_table("same", shape=[2])
        first = self.client.update_stream("py/shared")
        self.assertEqual(first.add_batch("same", [1], [1.0]).result(30).seq, 1)
        second = self.client.update_stream("py/shared")
        self.assertEqual(second.add_batch("same", [1], [1.0]).result(30).seq, 2)
        # The first learns of it when the server ends its session (ABORTED);
        # a batch sent meanwhile fails at its future, applied by nobody.
        try:
            pending = first.add_batch("same", [1], [1.0])
            with self.assertRaises(CcbetaError) as e:
                pending.result(30)
            error = e.exception
        except CcbetaError as e:  # it knew already
            error = e
        self.assertEqual(error.code, grpc.StatusCode.ABORTED)
        self.assertRegex(error.details, "another update session took over producer 'py/shared'.*"
                         "one session per producer id")
        with self.assertRaisesRegex(CcbetaError, "took over"):
            first.add_batch("same", [1], [1.0])
        self.assertEqual(first.reconnects, 0)  # not retried: it would take the other's seqs
        self.assertEqual(second.add_batch("same", [1], [1.0]).result(30).seq, 3)
        first.close(raise_errors=False)
        second.close()
        self.assertEqual(self.client.lookup("same", [1])[0].count, 3)

    def test_a_stream_away_while_another_session_used_its_producer_id_fails(self):
        self.client.create_table("away", shape=[2])
        away = self.client.update_stream("py/away", max_backoff=0.05, timeout=60)
        self.assertEqual(away.add_batch("away", [0], [1.0]).result(30).seq, 1)
        away.drain(durable=True)
        self.assertEqual(self.daemon.stop(), 0)
        # Meanwhile the same database on another socket, where another
        # session of the producer applies two batches.
        other = Daemon(temp_folder(self))
        other.args[2] = "--db=" + os.path.join(self.folder, "ccbeta.db")
        other.start()
        with Client(other.target) as elsewhere, elsewhere.update_stream("py/away") as s2:
            self.assertEqual([s2.add_batch("away", [0], [1.0]).result(30).seq for _ in range(2)],
                             [2, 3])
            s2.drain(durable=True)
        self.assertEqual(other.stop(), 0)
        pending = away.add_batch("away", [0], [1.0])  # sent when its server is back
        self.daemon.start()
        with self.assertRaisesRegex(CcbetaError, "another session used producer 'py/away' while "
                                    "this stream was disconnected \\(the server has applied up to "
                                    "seq 3, this stream sent up to 1\\)") as e:
            pending.result(30)
        self.assertEqual(e.exception.code, grpc.StatusCode.ABORTED)
        away.close(raise_errors=False)
        self.assertEqual(self.client.lookup("away", [0])[0].count, 3)  # nothing claimed or lost

    def test_several_on_result_exceptions_are_counted(self):
        self.client.create_table("cbs", shape=[2])

        def on_result(r):
            raise RuntimeError(f"bug at {r.seq}")

        with self.client.update_stream("py/cbs", on_result=on_result) as stream:
            for _ in range(3):
                stream.add_batch("cbs", [0], [1.0]).result(30)
            with self.assertRaisesRegex(RuntimeError, "bug at 1") as e:
                stream.drain(timeout=30)
            self.assertEqual(e.exception.__notes__,
                             ["on_result raised 2 more exceptions since the last drain"])
            stream.drain(timeout=30)

    def test_an_exception_in_on_result_does_not_stop_the_stream(self):
        self.client.create_table("cb", shape=[2])
        seen = []

        def on_result(r):
            seen.append(r.seq)
            if len(seen) == 2:
                raise RuntimeError("the learner's own bug")

        with self.client.update_stream("py/cb", on_result=on_result) as stream:
            futures = [stream.add_batch("cb", [0], [1.0]) for _ in range(5)]
            self.assertEqual([f.result(30).seq for f in futures], [1, 2, 3, 4, 5])
            with self.assertRaisesRegex(RuntimeError, "the learner's own bug"):
                stream.drain(timeout=30)
            stream.add_batch("cb", [0], [1.0]).result(30)
            stream.drain(timeout=30)  # raised once
        self.assertEqual(seen, [1, 2, 3, 4, 5, 6])

    def test_inputs_that_would_end_a_stream_are_refused_at_the_call(self):
        self.client.create_table("inp", shape=[4])
        with self.client.update_stream("py/inputs") as stream:
            with self.assertRaisesRegex(TypeError, "the table name is 5 \\(int\\): a str"):
                stream.add_batch(5, [1], [1.0])
            with self.assertRaisesRegex(ValueError, "lone surrogate"):
                stream.add("\ud800", 1, 1.0)
            with self.assertRaisesRegex(ValueError, "value at index 0 is too large"):
                stream.add("inp", 1, 10**400)
            self.assertEqual(stream.add_batch("inp", [1], [1.0]).result(30).seq, 1)
        with self.assertRaisesRegex(ValueError, "200 bytes of UTF-8: at most 128"):
            self.client.update_stream("p" * 200)
        with self.assertRaisesRegex(ValueError, "2-D numpy array"):
            self.client.lookup("inp", numpy.array([[1, 2]]))
        for shape, why in (([True], "dimension 0 is True"), ([2**32], "dimension 0 is 4294967296")):
            with self.assertRaisesRegex(ValueError, why):
                self.client.create_table("bad", shape=shape)
        with self.assertRaisesRegex(TypeError, "a str"):
            self.client.create_table(b"bad", shape=[2])
        with self.assertRaisesRegex(ValueError, "start_key is -1"):
            list(self.client.scan("inp", start_key=-1))
        with self.assertRaisesRegex(ValueError, "min_interval_ms is -1"):
            next(self.client.watch("inp", min_interval_ms=-1))
        self.assertEqual([t.name for t in self.client.list_tables()], ["inp"])
        # Rules: enum parameters by name, and nonsense refused.
        r = rule("ccbeta", normalisation="raw", weighting="cc2")
        self.assertEqual((r.ccbeta.normalisation, r.ccbeta.weighting),
                         (pb.NORMALISATION_RAW, pb.WEIGHTING_CC2))
        with self.assertRaisesRegex(ValueError, "normalisation is one of sign, raw"):
            rule("ccbeta", normalisation="rawish")
        with self.assertRaisesRegex(ValueError, "\"sign\" or \"raw\""):
            ccbeta_rule(normalisation="bogus")
        with self.assertRaisesRegex(TypeError, "a number"):
            rule("fixed", beta="0.1")

    def test_standard_services(self):
        """Health, reflection (v1alpha) and channelz, spoken with raw protobuf bytes."""
        channel = self.client.channel
        check = channel.unary_unary("/grpc.health.v1.Health/Check")
        self.assertEqual(check(b"", timeout=10), b"\x08\x01")  # status: SERVING
        info = channel.stream_stream(
            "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo")
        # ServerReflectionRequest{list_services: ""} is field 7, an empty string.
        replies = list(info(iter([b"\x3a\x00"]), timeout=10))
        self.assertEqual(len(replies), 1)
        self.assertIn(b"ccbeta.v1.Estimators", replies[0])
        servers = channel.unary_unary("/grpc.channelz.v1.Channelz/GetServers")
        self.assertGreater(len(servers(b"", timeout=10)), 0)

    def test_example_runs(self):
        out = subprocess.run([sys.executable, EXAMPLE, "--target", self.daemon.target],
                             check=True, capture_output=True, text=True, timeout=120).stdout
        self.assertIn("ccBeta Q", out)
        self.assertEqual(len(out.strip().splitlines()), 1 + 20 + 2)


class SecurityTest(unittest.TestCase):
    """Mutual TLS and tokens, certificates made by deploy/make-certs.sh."""

    def test_mutual_tls_and_tokens(self):
        folder = temp_folder(self, "ccbeta-py-tls-")
        pki = os.path.join(folder, "pki")
        subprocess.run(["bash", MAKE_CERTS, pki, "--client", "robot"], check=True,
                       capture_output=True)
        tokens = os.path.join(folder, "tokens")
        with open(tokens, "w") as f:
            f.write("write-token-0123456789 write py.\nread-token-0123456789 read\n")
        os.chmod(tokens, 0o600)
        tls = dict(tls_ca=os.path.join(pki, "ca.pem"), tls_cert=os.path.join(pki, "robot.pem"),
                   tls_key=os.path.join(pki, "robot.key"))
        daemon = Daemon(folder, ["--tls_cert=" + os.path.join(pki, "server.pem"),
                                 "--tls_key=" + os.path.join(pki, "server.key"),
                                 "--tls_client_ca=" + os.path.join(pki, "ca.pem"),
                                 "--tokens=" + tokens],
                        token="write-token-0123456789", **tls)
        daemon.start()
        try:
            writer = Client(daemon.target, token="write-token-0123456789", **tls)
            writer.create_table("py.q", shape=[4])
            with writer.update_stream("py/secure") as stream:
                stream.add_batch("py.q", [1, 1], [2.0, 4.0])
                stream.drain(timeout=30, durable=True)
            reader = Client(daemon.target, token="read-token-0123456789", **tls)
            self.assertEqual(reader.lookup("py.q", [1])[0].count, 2)
            with self.assertRaises(CcbetaError) as e:
                reader.create_table("py.r", shape=[4])
            self.assertEqual(e.exception.code, grpc.StatusCode.PERMISSION_DENIED)
            # An update stream with a read token stops at once and says why
            # (it used to retry until the drain timed out).
            # The refusal may arrive before the first add (then add raises
            # it, as a sanitized server answered in CI) or after (drain).
            with reader.update_stream("py/refused") as refused:
                with self.assertRaises(CcbetaError) as e:
                    refused.add("py.q", 1, 1.0)
                    refused.drain(timeout=60, durable=True)
                self.assertEqual(e.exception.code, grpc.StatusCode.PERMISSION_DENIED)
                self.assertIn("refused the update session", e.exception.details)
                with self.assertRaises(CcbetaError) as e:
                    refused.add("py.q", 1, 1.0)
                self.assertEqual(e.exception.code, grpc.StatusCode.PERMISSION_DENIED)
                self.assertEqual(refused.reconnects, 0)
            with self.assertRaises(CcbetaError) as e:
                writer.create_table("other", shape=[4])  # outside its prefix
            self.assertEqual(e.exception.code, grpc.StatusCode.PERMISSION_DENIED)
            with self.assertRaises(CcbetaError) as e:
                Client(daemon.target, timeout=5, **tls).list_tables()
            self.assertEqual(e.exception.code, grpc.StatusCode.UNAUTHENTICATED)
            with self.assertRaises(CcbetaError) as e:  # no client certificate
                Client(daemon.target, timeout=5, tls_ca=tls["tls_ca"],
                       token="read-token-0123456789").list_tables()
            self.assertEqual(e.exception.code, grpc.StatusCode.UNAVAILABLE)
            for c in (writer, reader):
                c.close()
        finally:
            self.assertEqual(daemon.stop(), 0)


if __name__ == "__main__":
    unittest.main(verbosity=2)

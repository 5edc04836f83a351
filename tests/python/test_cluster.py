"""The Python client against a cluster: a real etcd member (Debian's
etcd-server, on unix sockets) and two real ccbetad nodes. Calls made
through the node that does not serve a table follow it to its primary;
with follow_moved off, the refusal names it."""

import concurrent.futures
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
import unittest

import grpc

from ccbeta import CcbetaError, Client
from ccbeta.v1 import ccbeta_pb2 as pb
from ccbeta.v1 import ccbeta_pb2_grpc as pb_grpc

CCBETAD = os.environ["CCBETAD"]
ETCD = "/usr/bin/etcd"


def wait_until(what, predicate, seconds=30.0, explain=lambda: ""):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} did not happen within {seconds} s\n{explain()}")


class ClusterTest(unittest.TestCase):
    def setUp(self):
        self.assertTrue(os.access(ETCD, os.X_OK),
                        f"{ETCD} is missing: deploy/install-deps.sh installs etcd-server")
        self.folder = tempfile.mkdtemp(prefix="ccbeta-py-cluster-")
        self.addCleanup(shutil.rmtree, self.folder, True)
        self.processes = []
        self.killed = []  # by the test, on purpose
        # etcd's unix://NAME listens on NAME in its working folder.
        self.start([ETCD, "--name", "m0", "--data-dir", "m0.etcd",
                    "--listen-client-urls", "unix://client:0",
                    "--advertise-client-urls", "unix://client:0",
                    "--listen-peer-urls", "unix://peer:0",
                    "--initial-advertise-peer-urls", "unix://peer:0",
                    "--initial-cluster", "m0=unix://peer:0"], "etcd.log")
        etcd = "unix:" + os.path.join(self.folder, "client:0")
        # Its socket is there before it has elected itself; this line is not.
        wait_until("etcd serving", lambda: "ready to serve client requests" in open(
            os.path.join(self.folder, "etcd.log"), errors="replace").read())
        self.nodes = {}
        for name in ("a", "b"):
            address = "unix:" + os.path.join(self.folder, name + ".sock")
            self.start([CCBETAD, "--listen=" + address,
                        "--db=" + os.path.join(self.folder, name + ".db"),
                        "--etcd=" + etcd, "--node_id=node-" + name, "--advertise=" + address,
                        "--node_lease=2s"], name + ".log")
            self.nodes[name] = address
            self.node_process = getattr(self, "node_process", {})
            self.node_process[name] = self.processes[-1]
        for address in self.nodes.values():
            wait_until("both nodes registered", lambda a=address: self.live_nodes(a) == 2,
                       explain=self.logs)

    def start(self, args, log):
        with open(os.path.join(self.folder, log), "wb") as out:
            p = subprocess.Popen(args, cwd=self.folder, stdout=subprocess.DEVNULL, stderr=out)
        self.processes.append(p)
        # Killed even when setUp fails (tearDown then does not run), so that
        # a failed run leaves no etcd or node behind.
        self.addCleanup(lambda: p.poll() is not None or (p.kill(), p.wait()))

    def logs(self):
        return "".join(f"--- {name}\n" + open(os.path.join(self.folder, name), errors="replace").read()
                       for name in ("a.log", "b.log"))

    def live_nodes(self, address):
        with Client(address, timeout=1) as probe:
            try:
                return len(probe.locate().nodes)
            except CcbetaError:
                return -1

    def tearDown(self):
        for p in reversed(self.processes):  # the nodes, then etcd
            p.terminate()
            code = p.wait(timeout=30)
            if p.args[0] == CCBETAD and p not in self.killed:  # (etcd ends by the signal)
                self.assertEqual(code, 0, self.logs())

    def table_on(self, client, node, prefix, shape):
        """Of eight tables PREFIX0..7 made through `client`, one `node` serves."""
        for i in range(8):
            client.create_table(f"{prefix}{i}", shape)
        on = [l.table for l in client.locate().locations if l.primary_node == node]
        self.assertTrue(on, f"rendezvous hashing put none of eight tables on {node}")
        return on[0]

    def test_calls_follow_a_table_to_its_primary(self):
        with Client(self.nodes["a"]) as a:
            for i in range(8):
                a.create_table(f"t{i}", [4, 2])
            located = a.locate()
            self.assertEqual([l.table for l in located.locations], [f"t{i}" for i in range(8)])
            self.assertEqual(sorted(n.node_id for n in located.nodes), ["node-a", "node-b"])
            on_b = [l.table for l in located.locations if l.primary_node == "node-b"]
            self.assertTrue(on_b, "rendezvous hashing put none of eight tables on node-b")
            table = on_b[0]
            # Made through node a, served by node b.
            self.assertEqual(a.get_table(table).name, table)
            self.assertEqual(len(a.lookup(table, [0, 1, 2])), 3)
            self.assertEqual(len(list(a.scan(table))), 8)
            self.assertNotIn(table, [t.name for t in a.list_tables()])
            self.assertEqual(a.locate([table]).locations[0].primary_address, self.nodes["b"])
            with self.assertRaises(CcbetaError) as unknown:
                a.locate(["nope"])
            self.assertEqual(unknown.exception.code, grpc.StatusCode.NOT_FOUND)

            a.follow_moved = False
            with self.assertRaises(CcbetaError) as refused:
                a.get_table(table)
            self.assertEqual(refused.exception.code, grpc.StatusCode.FAILED_PRECONDITION)
            self.assertIsInstance(refused.exception.moved, pb.TableLocation)
            self.assertEqual(refused.exception.moved.primary_node, "node-b")
            self.assertEqual(refused.exception.moved.primary_address, self.nodes["b"])
            with self.assertRaises(CcbetaError) as scan_refused:
                list(a.scan(table))
            self.assertEqual(scan_refused.exception.moved.primary_node, "node-b")

    def test_update_streams_follow_a_table_to_its_primary_and_apply_once(self):
        with Client(self.nodes["a"]) as a:
            for i in range(8):
                a.create_table(f"u{i}", [4, 2])
            on_b = [l.table for l in a.locate().locations if l.primary_node == "node-b"]
            self.assertTrue(on_b, "rendezvous hashing put none of eight tables on node-b")
            table = on_b[0]
            # A streaming session opened through node a goes to node b.
            stream = a.update_stream("robot/" + table, table=table, max_batch=4)
            futures = [stream.add(table, i % 8, 0.5 * i) for i in range(40)]
            stream.drain(durable=True)
            self.assertEqual([f.result().seq for f in futures[::4]], list(range(1, 11)))
            stream.close()
            self.assertGreaterEqual(stream.reconnects, 1)
            # And a lockstep handle's.
            with a.table(table, producer_id="robot/lockstep") as q:
                for i in range(5):
                    self.assertEqual(q.apply([1], [1.0]).seq, i + 1)
                q.sync()
            self.assertEqual(a.get_table(table).total_updates, 45)
            self.assertEqual(a.sync("robot/" + table, table), 10)
            # Without following, the stream fails with the table's location.
            a.follow_moved = False
            refused = a.update_stream("robot/x", table=table)
            with self.assertRaises(CcbetaError) as failed:
                refused.add(table, 0, 1.0)
                refused.drain()
            self.assertEqual(failed.exception.code, grpc.StatusCode.FAILED_PRECONDITION)
            refused.close(raise_errors=False)

    def test_a_stream_with_seeds_resumes_exactly_once_where_its_table_failed_over(self):
        with Client(self.nodes["a"]) as a:
            table = self.table_on(a, "node-a", "f", [8])
            wait_until("node-b in sync", lambda: list(
                a.locate([table]).locations[0].in_sync_nodes) == ["node-b"], explain=self.logs)
        learner = Client(self.nodes["a"], seeds=[self.nodes["b"]], keepalive_time=1,
                         keepalive_timeout=1)
        sent = [0] * 8
        stream = learner.update_stream("robot/" + table, table=table, max_batch=16)
        futures = []

        def add(n):
            for i in range(n):
                futures.append(stream.add(table, i % 8, 1.0))
                sent[i % 8] += 1

        add(2000)
        stream.drain(durable=True)
        add(1000)  # in flight when the primary dies
        self.node_process["a"].kill()
        self.node_process["a"].wait()
        self.killed.append(self.node_process["a"])
        add(2000)
        stream.drain(timeout=60, durable=True)
        self.assertTrue(all(f.result().error is None for f in futures))
        stream.close()
        learner.close()
        with Client(self.nodes["b"]) as b:
            location = b.locate([table]).locations[0]
            self.assertEqual((location.primary_node, location.epoch), ("node-b", 2))
            counts = [e.count for e in b.lookup(table, list(range(8)))]
            self.assertEqual(counts, sent, "each update applied exactly once")


    def test_with_its_node_dead_unary_calls_ask_the_seeds(self):
        with Client(self.nodes["a"]) as a:
            table = self.table_on(a, "node-b", "s", [4])
        self.node_process["a"].kill()
        self.node_process["a"].wait()
        self.killed.append(self.node_process["a"])
        with Client(self.nodes["a"], timeout=5, seeds=[self.nodes["b"]]) as client:
            self.assertEqual(client.get_table(table).name, table)
            self.assertEqual(len(client.lookup(table, [0, 1])), 2)
            self.assertEqual(len(list(client.scan(table))), 4)
            client.reset_table(table)
            self.assertEqual(sorted(n.node_id for n in client.locate().nodes)[-1], "node-b")
            # (Calls about one node stay there.)
            with self.assertRaises(CcbetaError) as alone:
                client.server_info()
            self.assertEqual(alone.exception.code, grpc.StatusCode.UNAVAILABLE)
            # Draining, through the seed: node-b is the only live node left
            # once node-a's lease lapses, so its tables stay; the mark is set.
            wait_until("node-a gone", lambda: [n.node_id for n in client.locate().nodes] == ["node-b"])
            self.assertFalse(client.drain_node("node-b"))
            self.assertTrue(client.locate().nodes[0].draining)
            self.assertTrue(client.drain_node("node-b", undo=True))
            self.assertFalse(client.locate().nodes[0].draining)
            self.assertFalse(client.drain_node("node-b", undo=True), "not drained: nothing to undo")
            with self.assertRaises(CcbetaError) as bad:
                client.drain_node("no such id!")
            self.assertEqual(bad.exception.code, grpc.StatusCode.INVALID_ARGUMENT)
            with self.assertRaises(CcbetaError) as moved:
                client.move_table(table, "node-z")
            self.assertEqual(moved.exception.code, grpc.StatusCode.FAILED_PRECONDITION)
        with Client(self.nodes["a"], timeout=2) as without_seeds:
            with self.assertRaises(CcbetaError) as down:
                without_seeds.get_table(table)
            self.assertEqual(down.exception.code, grpc.StatusCode.UNAVAILABLE)


    def test_a_unary_call_during_a_move_waits_until_the_table_is_served_again(self):
        """While a move waits for its new node (stopped here, so that it
        gives up), the table is served nowhere (UNAVAILABLE with the moved
        trailer and no address): get_table waits and asks again."""
        with Client(self.nodes["a"]) as a:
            table = self.table_on(a, "node-a", "m", [4])
            wait_until("node-b in sync", lambda: list(
                a.locate([table]).locations[0].in_sync_nodes) == ["node-b"])
            b = self.node_process["b"]
            b.send_signal(signal.SIGSTOP)
            self.addCleanup(lambda: b.poll() is not None or b.send_signal(signal.SIGCONT))
            # Applied at node-a; node-b acknowledges none of it.
            a.table(table, producer_id="mover-test").apply([0], [1.0])
            outcome = {}

            def move():
                try:
                    outcome["moved"] = a.move_table(table, "node-b")
                except CcbetaError as e:
                    outcome["error"] = e
            mover = threading.Thread(target=move)
            mover.start()
            time.sleep(0.3)  # fenced by now, waiting for node-b
            asked = time.monotonic()
            with Client(self.nodes["a"], timeout=10) as reader:
                got = reader.get_table(table)
            waited = time.monotonic() - asked
            mover.join()
            b.send_signal(signal.SIGCONT)
            self.assertIn("error", outcome, "node-b, stopped, cannot take the table")
            self.assertEqual(got.name, table)
            self.assertGreater(waited, 0.5, "answered while the table was fenced?")


class FloodingNodeTest(unittest.TestCase):
    """A node that answers every Locate with 10,000 nodes (one of a
    5,000-byte address) and no primary, in this process: a hostile or
    broken cluster member. The client keeps 64 at most, none that long."""

    def test_a_node_that_names_thousands_of_nodes_is_not_believed_without_bound(self):
        locates = []

        class Flooding(pb_grpc.EstimatorsServicer):
            def Locate(self, request, context):
                locates.append(1)
                nodes = [pb.ClusterNode(address="unix:/nonexistent/" + "a" * 5000)]
                nodes += [pb.ClusterNode(address=f"unix:/nonexistent/n{i}") for i in range(10000)]
                return pb.LocateResponse(
                    nodes=nodes, locations=[pb.TableLocation(table=t) for t in request.tables])

        folder = tempfile.mkdtemp(prefix="ccbeta-py-flood-")
        self.addCleanup(shutil.rmtree, folder, True)
        target = "unix:" + os.path.join(folder, "flood.sock")
        server = grpc.server(concurrent.futures.ThreadPoolExecutor(max_workers=2))
        pb_grpc.add_EstimatorsServicer_to_server(Flooding(), server)
        server.add_insecure_port(target)
        server.start()
        self.addCleanup(server.stop, None)
        with Client(target, seeds=["unix:/nonexistent/seed"]) as client:
            for _ in range(2):  # the second time, every node it kept is asked
                self.assertIsNone(client._relocate("t"))
            known = client.known_nodes()
        self.assertEqual(len(locates), 2)
        self.assertEqual(len(known), 64)
        self.assertEqual(known[:3], [target, "unix:/nonexistent/seed", "unix:/nonexistent/n0"])
        self.assertTrue(all(len(a) <= 1024 for a in known))

    def test_seeds_that_never_answer_are_asked_no_longer_than_the_timeout(self):
        # Found in review: each of them was asked for up to 2 s, whatever
        # the timeout (5 of them: 10 s for a 3-s client).
        folder = tempfile.mkdtemp(prefix="ccbeta-py-holes-")
        self.addCleanup(shutil.rmtree, folder, True)
        seeds = []
        for i in range(5):
            hole = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.addCleanup(hole.close)
            hole.bind(os.path.join(folder, f"hole{i}"))
            hole.listen(64)  # and never accepts: connected, never answered
            seeds.append("unix:" + os.path.join(folder, f"hole{i}"))
        with Client("unix:" + os.path.join(folder, "nobody"), seeds=seeds, timeout=3) as client:
            start = time.monotonic()
            self.assertIsNone(client._relocate("t"))
            took = time.monotonic() - start
        print(f"5 seeds that never answer asked for {took:.2f} s (timeout 3 s)")
        self.assertLess(took, 4.5)


if __name__ == "__main__":
    unittest.main()

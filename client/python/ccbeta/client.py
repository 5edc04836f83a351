"""The ccbeta client: typed calls and the exactly-once update stream.

Stubs come from proto/ccbeta/v1/ccbeta.proto, generated at build time by
protoc and grpc_python_plugin into ccbeta/v1/ beside this file.
"""

import collections
import concurrent.futures
import dataclasses
import itertools
import numbers
import queue
import re
import threading
import time
import weakref
from typing import Callable, Iterator, List, Optional, Sequence

import grpc

try:  # results as numpy arrays where numpy is installed (Debian's python3-numpy)
    import numpy
except ImportError:
    numpy = None

from ccbeta.v1 import ccbeta_pb2 as pb
from ccbeta.v1 import ccbeta_pb2_grpc as pb_grpc


class CcbetaError(Exception):
    """A failed call: `code` is the grpc.StatusCode, `details` the server's
    message. In a cluster, a call about a table another node serves has
    `moved`: that table's TableLocation (primary node and address)."""

    def __init__(self, code: grpc.StatusCode, details: str, moved=None):
        super().__init__(f"{code.name}: {details}")
        self.code = code
        self.details = details
        self.moved = moved


def _moved(error: grpc.RpcError):
    """The TableLocation of a refusal for a table another node serves
    (ccbeta.proto, "Clusters"), or None."""
    for key, value in (error.trailing_metadata() or ()):
        if key == "ccbeta-moved-bin":
            try:
                return pb.TableLocation.FromString(value)
            except Exception:  # not ours to trust: treated as no location
                return None
    return None


def _error(e: grpc.RpcError) -> "CcbetaError":
    return CcbetaError(e.code(), e.details(), _moved(e))


# Refusals at session open that retrying cannot get past.
_FINAL_OPEN_ERRORS = frozenset({grpc.StatusCode.PERMISSION_DENIED,
                                grpc.StatusCode.UNAUTHENTICATED,
                                grpc.StatusCode.INVALID_ARGUMENT,
                                grpc.StatusCode.FAILED_PRECONDITION,  # in a cluster: no table
                                grpc.StatusCode.UNIMPLEMENTED})


# Ends of an open session that retrying cannot get past. ABORTED: another
# session opened this producer id; reconnecting would take its batches'
# seqs for ours, and the two would take the producer from each other.
_FINAL_AFTER_OPEN = frozenset({grpc.StatusCode.ABORTED, grpc.StatusCode.INVALID_ARGUMENT,
                               grpc.StatusCode.FAILED_PRECONDITION,
                               grpc.StatusCode.PERMISSION_DENIED,
                               grpc.StatusCode.UNAUTHENTICATED})

_MAX_KEY = 2**64 - 1


def _check_text(value, what: str, max_bytes: Optional[int] = None) -> str:
    """A string field: a str that is valid Unicode (a lone surrogate cannot be
    sent as UTF-8, and a non-str killed the stream's thread), within
    `max_bytes` of UTF-8."""
    if not isinstance(value, str):
        raise TypeError(f"{what} is {value!r} ({type(value).__name__}): a str")
    try:
        size = len(value.encode("utf-8"))
    except UnicodeEncodeError:
        raise ValueError(f"{what} {value!r} is not valid Unicode (a lone surrogate)") from None
    if max_bytes is not None and size > max_bytes:
        raise ValueError(f"{what} is {size} bytes of UTF-8: at most {max_bytes}")
    return value


def _check_whole(value, what: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        raise ValueError(f"{what} is {value!r}: a whole number from {low} to {high}")
    return int(value)


def _array(values, dtype):
    """`values` as a numpy array of `dtype` where numpy is installed, else a list."""
    return numpy.asarray(values, dtype=dtype) if numpy is not None else list(values)


def _check_keys(keys) -> List[int]:
    """The keys as a list of ints, or TypeError/ValueError naming the bad one.

    Checked here, at the call: a float key once reached the stream's writer
    thread and killed it, and drain then said DEADLINE_EXCEEDED."""
    if numpy is not None and isinstance(keys, numpy.ndarray):
        if keys.ndim != 1:
            raise ValueError(f"keys are a {keys.ndim}-D numpy array: keys are flat indices "
                             "(state * actions + action) in a 1-D array")
        if keys.dtype.kind not in "ui":
            raise TypeError(f"keys are a numpy array of {keys.dtype}: keys are integers "
                            "(a flat index: state * actions + action)")
        if keys.dtype.kind == "i" and keys.size and keys.min() < 0:
            raise ValueError(f"key at index {int(numpy.argmin(keys))} is {keys.min()}: keys are "
                             "from 0 to 2**64 - 1")
        return keys.tolist()
    if isinstance(keys, (str, bytes)):
        raise TypeError("keys are a sequence of ints, not a string")
    out = []
    for i, k in enumerate(keys):
        if isinstance(k, bool) or not isinstance(k, numbers.Integral):
            raise TypeError(f"key at index {i} is {k!r} ({type(k).__name__}): keys are "
                            "ints (a flat index: state * actions + action)")
        if not 0 <= k <= _MAX_KEY:
            raise ValueError(f"key at index {i} is {k}: keys are from 0 to 2**64 - 1")
        out.append(int(k))
    return out


def _check_values(values) -> List[float]:
    if numpy is not None and isinstance(values, numpy.ndarray):
        if values.ndim != 1:
            raise ValueError(f"values are a {values.ndim}-D numpy array: one value per key, 1-D")
        if values.dtype.kind not in "uif":
            raise TypeError(f"values are a numpy array of {values.dtype}: values are real numbers")
        return values.astype(float).tolist()
    if isinstance(values, (str, bytes)):
        raise TypeError("values are a sequence of numbers, not a string")
    out = []
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise TypeError(f"value at index {i} is {v!r} ({type(v).__name__}): values are "
                            "real numbers")
        try:
            out.append(float(v))
        except OverflowError:
            raise ValueError(f"value at index {i} is too large for a double") from None
    return out


_MAX_HOPS = 3  # a call follows a moved table at most this many times
# The nodes a client keeps to ask where a table went (the target and the
# seeds always), and the longest address it keeps.
_MAX_KNOWN_NODES = 64
_MAX_KNOWN_ADDRESS = 1024
# How a connection ends when its node stopped answering: a stream with
# seeds then asks where its table is.
_RELOCATE_AFTER = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED,
                   grpc.StatusCode.CANCELLED)


def _first_and_rest(responses):
    """The responses of a server stream, its first read now (so that a
    refusal raises here) and the rest as they come."""
    it = iter(responses)
    try:
        first = [next(it)]
    except StopIteration:
        first = []
    return itertools.chain(first, it)


def ccbeta_rule(k=None, min_beta=None, max_beta=None, normalisation="sign", weighting="cc"):
    """A ccBeta rule; unset parameters take the paper's values (0.9, 0.01, 1.0).
    normalisation is "sign" or "raw", weighting "cc" or "cc2"."""
    if normalisation not in ("sign", "raw"):
        raise ValueError(f"normalisation is {normalisation!r}: \"sign\" or \"raw\"")
    if weighting not in ("cc", "cc2"):
        raise ValueError(f"weighting is {weighting!r}: \"cc\" or \"cc2\"")
    r = pb.CcBetaRule(normalisation=pb.NORMALISATION_RAW if normalisation == "raw" else
                      pb.NORMALISATION_SIGN,
                      weighting=pb.WEIGHTING_CC2 if weighting == "cc2" else pb.WEIGHTING_CC)
    if k is not None:
        r.k = k
    if min_beta is not None:
        r.min_beta = min_beta
    if max_beta is not None:
        r.max_beta = max_beta
    return pb.Rule(ccbeta=r)


def fixed_rule(beta: float):
    """A fixed step size, beta in (0, 1]."""
    return pb.Rule(fixed=pb.FixedRule(beta=beta))


def reducing_rule():
    """beta = 1/i for the i-th update: the running mean of an entry's returns."""
    return pb.Rule(reducing=pb.ReducingRule())


# Parameters a rule cannot do without (every other one has a default).
_REQUIRED_PARAMS = {"fixed": ("beta",)}


def rule(kind, **params):
    """Any rule of the API by its name, parameters by keyword; unset ones take
    their defaults (docs/RULES.md). E.g. rule("idbd", theta=0.02),
    rule("ccpersist"). Ranges are checked by the server."""
    field = pb.Rule.DESCRIPTOR.fields_by_name.get(kind)
    if field is None or field.containing_oneof is None:
        raise ValueError("unknown rule %r; the rules are %s" % (
            kind, ", ".join(f.name for f in pb.Rule.DESCRIPTOR.oneofs[0].fields)))
    message = getattr(pb, field.message_type.name)()
    missing = [n for n in _REQUIRED_PARAMS.get(kind, ()) if n not in params]
    if missing:
        raise ValueError("%s needs %s (e.g. rule(%r, %s=0.1))" % (
            kind, ", ".join(missing), kind, missing[0]))
    for name, value in params.items():
        if name not in field.message_type.fields_by_name:
            raise ValueError("%s has no parameter %r; it has %s" % (
                kind, name, ", ".join(field.message_type.fields_by_name) or "none"))
        enum = field.message_type.fields_by_name[name].enum_type
        if enum is not None and isinstance(value, str):
            # "raw" for NORMALISATION_RAW, "cc2" for WEIGHTING_CC2
            by_name = {v.name.split("_", 1)[1].lower(): v.number for v in enum.values}
            if value not in by_name:
                raise ValueError("%s %s is one of %s" % (kind, name, ", ".join(by_name)))
            value = by_name[value]
        elif isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError("%s %s is %r: a number" % (kind, name, value))
        setattr(message, name, value)
    return pb.Rule(**{kind: message})


class _TokenInterceptor(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor,
                        grpc.StreamStreamClientInterceptor):
    """Adds "authorization: Bearer TOKEN" to every call on the channel.

    gRPC's own call credentials refuse plaintext channels, which tokens may
    use on loopback (ccbetad --allow_insecure_tokens) and unix sockets.
    """

    def __init__(self, token: str):
        self._header = ("authorization", "Bearer " + token)

    def _details(self, details):
        return details._replace(metadata=list(details.metadata or []) + [self._header])

    def intercept_unary_unary(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_unary_stream(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_stream_stream(self, continuation, details, request_iterator):
        return continuation(self._details(details), request_iterator)


def _read(path: Optional[str]) -> Optional[bytes]:
    if path is None:
        return None
    with open(path, "rb") as f:
        return f.read()


class Client:
    """Typed calls, one per rpc. Each raises CcbetaError on failure.

    TLS: `tls_ca` is the PEM file of the CA that signed the server's
    certificate (None with `tls=True`: the system's CAs); `tls_cert` and
    `tls_key` are this client's, for mutual TLS; `tls_server_name` the name
    the server's certificate must carry if not the target's host. `token` is
    the bearer token to send with every call (docs/SECURITY.md).

    In a cluster (docs/CLUSTER.md): `seeds` are other nodes' addresses.
    When the node serving an update stream's table stops answering (it
    died, or is cut off, and the table fails over), the stream asks the
    target, the seeds and the live nodes they name where the table is now,
    and resumes there. So do the calls about one table (get_table, lookup,
    delete_table, reset_table, restore, move_table, and scan before its
    first page) when their node does not answer, once; and create_table,
    locate and drain_node, which any node answers, go to the first other
    node that does. Calls about one node (list_tables, server_info, sync,
    backup) do not. `keepalive_time` and `keepalive_timeout` (seconds; 0: no
    pings) let a call notice a server gone silent.
    """

    def __init__(self, target: str, timeout: float = 30.0, *, tls: bool = False,
                 tls_ca: Optional[str] = None, tls_cert: Optional[str] = None,
                 tls_key: Optional[str] = None, tls_server_name: Optional[str] = None,
                 token: Optional[str] = None, seeds: Sequence[str] = (),
                 keepalive_time: float = 10.0, keepalive_timeout: float = 5.0):
        # grpc.min_reconnect_backoff_ms is not a backoff: gRPC takes it as
        # the time one connection attempt may take (handshakes and the
        # server's first SETTINGS frame). Left at 100 ms, any slower
        # handshake failed UNAVAILABLE at once; 20 s is gRPC's default.
        options = [("grpc.initial_reconnect_backoff_ms", 100),
                   ("grpc.min_reconnect_backoff_ms", 20000),
                   ("grpc.max_reconnect_backoff_ms", 2000)]
        if keepalive_time > 0:
            # While a call is under way, a ping after `keepalive_time` s
            # without a frame, and the connection given up when it is not
            # answered within `keepalive_timeout` s: a server that went
            # silent (stopped, cut off) ends the call, and a stream
            # reconnects (in a cluster, where its table failed over).
            options += [("grpc.keepalive_time_ms", max(1000, int(keepalive_time * 1000))),
                        ("grpc.keepalive_timeout_ms", max(1, int(keepalive_timeout * 1000))),
                        ("grpc.http2.max_pings_without_data", 0)]
        if (tls_cert is None) != (tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        credentials = None
        if tls or tls_ca or tls_cert:
            if tls_server_name:
                options.append(("grpc.ssl_target_name_override", tls_server_name))
            credentials = grpc.ssl_channel_credentials(
                root_certificates=_read(tls_ca), private_key=_read(tls_key),
                certificate_chain=_read(tls_cert))

        def open_channel(to):  # (the raw channel, the one calls go on)
            raw = (grpc.secure_channel(to, credentials, options=options) if credentials
                   else grpc.insecure_channel(to, options=options))
            return raw, grpc.intercept_channel(raw, _TokenInterceptor(token)) if token else raw

        self._open_channel = open_channel
        self._raw_channel, self.channel = open_channel(target)
        self.stub = pb_grpc.EstimatorsStub(self.channel)
        self.timeout = timeout
        # In a cluster, a call refused because another node serves its table
        # is made again there (at most 3 times), over a channel opened with
        # these same options and kept; False: the CcbetaError is raised,
        # with the table's location in `moved`.
        self.follow_moved = True
        self._nodes = {}  # address -> (raw channel, stub), of moved calls
        self._nodes_lock = threading.Lock()
        # The nodes an update stream asks where its table is when its node
        # stops answering (a failover): the target, `seeds` (other nodes'
        # addresses), and the live nodes their answers name.
        self._known = [target] + [a for a in dict.fromkeys(seeds) if a != target]
        self._streams = weakref.WeakSet()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Closes the update streams opened from this client (what they have
        not sent is dropped: drain first), then the channel."""
        for stream in list(self._streams):
            stream.close(raise_errors=False)
        self._raw_channel.close()
        with self._nodes_lock:
            for raw, _ in self._nodes.values():
                raw.close()
            self._nodes.clear()

    def _stub_for(self, address: str):
        """The stub of the node at `address` (a moved call's), opened once."""
        with self._nodes_lock:
            if address not in self._nodes:
                raw, channel = self._open_channel(address)
                self._nodes[address] = (raw, pb_grpc.EstimatorsStub(channel))
            return self._nodes[address][1]

    def known_nodes(self) -> list:
        """The nodes this client asks where a table went when its node stops
        answering (see `seeds`), in the order it asks them."""
        with self._nodes_lock:
            return list(self._known)

    def _relocate(self, table: str):
        """The stub of `table`'s primary, asked of the nodes this client
        knows (Locate, at most 2 s each and `timeout` in all), or None when
        none names a live one."""
        with self._nodes_lock:
            known = list(self._known)
        end = time.monotonic() + self.timeout
        for address in known:
            left = end - time.monotonic()
            if left <= 0:
                break
            try:
                found = self._stub_for(address).Locate(pb.LocateRequest(tables=[table]),
                                                       timeout=min(left, 2.0))
            except grpc.RpcError:
                continue
            with self._nodes_lock:
                for node in found.nodes:
                    # Bounded: a node's answer is no reason to keep, or
                    # ask, without end.
                    if (node.address and len(node.address) <= _MAX_KNOWN_ADDRESS
                            and len(self._known) < _MAX_KNOWN_NODES
                            and node.address not in self._known):
                        self._known.append(node.address)
            if len(found.locations) == 1 and found.locations[0].primary_address:
                return self._stub_for(found.locations[0].primary_address)
        return None

    def _any_other(self):
        """The stub of the first node this client knows, other than the
        target, that answers (Locate, at most 2 s each and `timeout` in all);
        None for none."""
        with self._nodes_lock:
            others = list(self._known[1:])
        end = time.monotonic() + self.timeout
        for address in others:
            left = end - time.monotonic()
            if left <= 0:
                break
            stub = self._stub_for(address)
            try:
                stub.Locate(pb.LocateRequest(), timeout=min(left, 2.0))
                return stub
            except grpc.RpcError:
                continue
        return None

    def _unanswered(self, error) -> bool:
        """Whether `error` says the node did not answer (not a refusal),
        with another node to ask."""
        with self._nodes_lock:
            others = len(self._known) > 1
        return others and error.moved is None and error.code in (
            grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED,
            grpc.StatusCode.CANCELLED)

    def _follow(self, call, stub=None):
        """`call(stub)` on the server (or `stub`), and again on the node a
        refusal names while another node serves the table (see follow_moved)."""
        stub = stub or self.stub
        for hop in itertools.count():
            try:
                return call(stub)
            except grpc.RpcError as e:  # a grpc.Call: code(), details(), trailers
                error = _error(e)
            if (error.moved is None or not error.moved.primary_address or
                    not self.follow_moved or hop == _MAX_HOPS):
                raise error from None
            stub = self._stub_for(error.moved.primary_address)

    def _unary(self, name: str, request, table: Optional[str] = None, any_node: bool = False):
        """One call; when its node does not answer, once again where
        `table` is served (Locate of the known nodes) or, `any_node`, on
        the first other node that answers."""
        call = lambda stub: getattr(stub, name)(request, timeout=self.timeout)  # noqa: E731
        return self._reach(call, table, any_node)

    def _reach(self, call, table: Optional[str] = None, any_node: bool = False):
        """`call(stub)` on the target, following refusals to the table's
        primary; when its node does not answer, once again where `table` is
        served or, `any_node`, on the first other node that answers; while
        no node serves `table` (a failover or a move), again within the
        timeout."""
        try:
            return self._follow(call)
        except CcbetaError as error:
            failed = error
        if (table is not None or any_node) and self._unanswered(failed):
            there = self._any_other() if any_node else self._relocate(table)
            if there is not None:
                try:
                    return self._follow(call, there)
                except CcbetaError as error:
                    failed = error
        if table is None:
            raise failed
        return self._while_between_primaries(failed, table, call)

    def _while_between_primaries(self, error: CcbetaError, table: str, call):
        """While `error` says no node serves `table` at the moment
        (UNAVAILABLE with the moved trailer and no address: a failover or a
        move under way), `call` again where Locate says, backing off from
        50 ms to 500 ms, for at most the client's timeout; else raises the
        last error."""
        give_up = time.monotonic() + self.timeout
        delay = 0.05
        while (error.code == grpc.StatusCode.UNAVAILABLE and error.moved is not None
               and not error.moved.primary_address and time.monotonic() + delay < give_up):
            time.sleep(delay)
            delay = min(2 * delay, 0.5)
            try:
                return self._follow(call, self._relocate(table))
            except CcbetaError as again:
                error = again
        raise error

    def locate(self, tables: Sequence[str] = ()):
        """Where tables are served (a LocateResponse: `locations`, each with
        its primary node and address, and the cluster's live `nodes`); every
        table when `tables` is empty. A server alone answers for its own."""
        request = pb.LocateRequest(tables=[_check_text(t, "a table name") for t in tables])
        return self._unary("Locate", request, any_node=True)

    def server_info(self):
        """The server's version, git revision and uptime (a ServerInfo)."""
        return self._unary("GetServerInfo", pb.GetServerInfoRequest())

    def create_table(self, name: str, shape: Sequence[int], rule=None,
                     initial_estimate: float = 0.0, description: str = ""):
        """Creates table `name` of `shape` ([1024, 4]: 1024 states, 4 actions)
        with `rule` (ccbeta_rule(), rule("osa"), ...; None: ccBeta with the
        paper's settings). Returns the Table. Creating it again with the same
        configuration returns it; with another, ALREADY_EXISTS names what differs."""
        dims = [_check_whole(d, f"dimension {i}", 1, 2**32 - 1) for i, d in enumerate(shape)]
        if isinstance(initial_estimate, bool) or not isinstance(initial_estimate, numbers.Real):
            raise TypeError(f"initial_estimate is {initial_estimate!r}: a number")
        table = pb.Table(name=_check_text(name, "the table name"), shape=dims,
                         initial_estimate=initial_estimate,
                         description=_check_text(description, "the description"))
        if rule is not None:
            table.rule.CopyFrom(rule)
        return self._unary("CreateTable", pb.CreateTableRequest(table=table), any_node=True)

    def get_table(self, name: str):
        """The table's configuration and counters (a Table)."""
        return self._unary("GetTable", pb.GetTableRequest(name=name), name)

    def list_tables(self):
        """Every table (those a prefixed token covers)."""
        return list(self._unary("ListTables", pb.ListTablesRequest()).tables)

    def delete_table(self, name: str) -> None:
        """Deletes the table and every entry of it."""
        self._unary("DeleteTable", pb.DeleteTableRequest(name=name), name)

    def reset_table(self, name: str):
        """Puts every entry back to its initial state; returns the Table."""
        return self._unary("ResetTable", pb.ResetTableRequest(name=name), name)

    def lookup(self, table: str, keys: Sequence[int]):
        """The entries of `keys` (flat indices), in order: estimate, beta, count..."""
        request = pb.LookupRequest(table=_check_text(table, "the table name"),
                                   keys=_check_keys(keys))
        return list(self._unary("Lookup", request, table).entries)

    def scan(self, table: str, start_key: int = 0, limit: int = 0) -> Iterator:
        """Yields every entry from `start_key` in key order (`limit` at most,
        0: all), page by page."""
        request = pb.ScanRequest(table=_check_text(table, "the table name"),
                                 start_key=_check_whole(start_key, "start_key", 0, _MAX_KEY),
                                 limit=_check_whole(limit, "limit", 0, _MAX_KEY))
        # A refusal comes before any page: made again, it yields none twice;
        # so does a node that does not answer, before its first page.
        scan = lambda stub: _first_and_rest(stub.Scan(request, timeout=self.timeout))  # noqa: E731
        pages = self._reach(scan, table)
        try:
            for page in pages:
                yield from page.entries
        except grpc.RpcError as e:
            raise _error(e) from None

    def watch(self, table: str, keys: Sequence[int] = (),
              min_interval_ms: int = 0) -> Iterator[list]:
        """Yields the watched entries (every entry when `keys` is empty): their
        state first, then at most every `min_interval_ms` (0: the server's 100)
        the entries that changed, one list per update (an update that comes in
        parts is joined). Runs until the loop stops (the call is cancelled);
        raises CcbetaError NOT_FOUND if the table is deleted."""
        call = self.stub.Watch(pb.WatchRequest(
            table=_check_text(table, "the table name"), keys=_check_keys(keys),
            min_interval_ms=_check_whole(min_interval_ms, "min_interval_ms", 0, 2**32 - 1)))
        update = []
        try:
            for response in call:
                update.extend(response.entries)
                if not response.more:
                    whole, update = update, []
                    yield whole
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.CANCELLED:
                raise _error(e) from None
        finally:
            call.cancel()

    def restore(self, table: str, entries) -> int:
        """Writes entries back as `scan` returned them (rule_state included):
        the inverse of a scan. Returns how many were written; durable on return."""
        return self._unary("Restore", pb.RestoreRequest(table=table, entries=list(entries)),
                           table).restored

    def table(self, name: str, producer_id: Optional[str] = None) -> "Table":
        """A handle on table `name`. With a `producer_id` (stable across
        restarts) its `apply` sends batches in lockstep, exactly once."""
        return Table(self, name, producer_id)

    def sync(self, producer_id: str = "", table: str = "") -> int:
        """Waits until everything received is durable; `producer_id`'s durable
        seq (in a cluster, its seq for `table`, which is then required)."""
        return self._unary("Sync", pb.SyncRequest(producer_id=producer_id,
                                                  table=table)).durable_seq

    def move_table(self, table: str, node: str):
        """Moves `table`'s primary to node `node` of its cluster (MoveTable in
        ccbeta.proto; give a timeout long enough for the table to be copied):
        its new location, a TableLocation."""
        request = pb.MoveTableRequest(table=_check_text(table, "the table name"),
                                      node=_check_text(node, "the node id"))
        return self._unary("MoveTable", request, table)

    def drain_node(self, node: str, undo: bool = False) -> bool:
        """Drains node `node` of the cluster, or ends its draining (`undo`;
        DrainNode in ccbeta.proto): returns once the mark is in etcd,
        whether the node was marked drained before; its tables then move
        away (follow with locate(): `nodes[].draining`)."""
        request = pb.DrainNodeRequest(node=_check_text(node, "the node id"), undo=bool(undo))
        return self._unary("DrainNode", request, any_node=True).was_draining

    def backup(self, path: str) -> int:
        """An online, consistent copy in the server's --backup_dir; its size in bytes."""
        return self._unary("Backup", pb.BackupRequest(path=path)).bytes

    def update_stream(self, producer_id: str, on_result=None, **options) -> "UpdateStream":
        """An exactly-once stream of updates under `producer_id` (keep it
        stable across restarts: it is how the server knows what it applied).
        Options: see UpdateStream."""
        stream = UpdateStream(self.stub, producer_id, on_result, **options)
        if self.follow_moved:
            stream._stub_for = self._stub_for
            if len(self._known) > 1:
                stream._relocate = self._relocate
        self._streams.add(stream)
        return stream


class Table:
    """A handle on one table (Client.table). With a producer_id, `apply`
    sends batches in lockstep over an exactly-once stream of its own."""

    def __init__(self, client: Client, name: str, producer_id: Optional[str] = None):
        self.client = client
        self.name = name
        self._producer_id = producer_id
        self._stream: Optional[UpdateStream] = None

    def __enter__(self) -> "Table":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def get(self):
        """The table's configuration and counters (a Table message)."""
        return self.client.get_table(self.name)

    def lookup(self, keys: Sequence[int]):
        """The entries of `keys`, in order."""
        return self.client.lookup(self.name, keys)

    def estimates(self, keys: Sequence[int]):
        """The estimates of `keys`, in order: a numpy array where numpy is
        installed, else a list."""
        return _array([e.estimate for e in self.lookup(keys)], float)

    def scan(self, start_key: int = 0, limit: int = 0) -> Iterator:
        """Yields every entry from `start_key` in key order."""
        return self.client.scan(self.name, start_key, limit)

    def watch(self, keys: Sequence[int] = (), min_interval_ms: int = 0) -> Iterator[list]:
        """See Client.watch."""
        return self.client.watch(self.name, keys, min_interval_ms)

    def restore(self, entries) -> int:
        """See Client.restore."""
        return self.client.restore(self.name, entries)

    def reset(self):
        """Puts every entry back to its initial state."""
        return self.client.reset_table(self.name)

    def apply(self, keys: Sequence[int], values: Sequence[float],
              timeout: Optional[float] = None) -> "BatchResult":
        """Applies one batch, exactly once, and returns what it did per pair
        (estimates, betas, ccs, counts). A batch the server refuses raises its
        CcbetaError (nothing applied); one whose result went with a connection
        is read back (per key: a key listed twice gets its final state twice)
        and marked result_lost. Waits at most `timeout` (the client's) seconds:
        DEADLINE_EXCEEDED then means the batch is kept and applied once when
        the server is back, so do not send it again."""
        if not self._producer_id:
            raise ValueError(f"table({self.name!r}) needs a producer_id to apply")
        timeout = self.client.timeout if timeout is None else timeout
        if self._stream is None:
            self._stream = self.client.update_stream(self._producer_id, max_delay=0,
                                                     timeout=timeout, table=self.name)
        future = self._stream.add_batch(self.name, keys, values)
        try:
            result = future.result(timeout)
        except concurrent.futures.TimeoutError:
            raise CcbetaError(grpc.StatusCode.DEADLINE_EXCEEDED,
                              f"no result after {timeout} s; the batch is kept and applied once "
                              "when the server is back") from None
        finally:
            self._stream._errors.clear()  # raised here, not again at close
        if result.result_lost:
            entries = self.lookup(result.keys)
            result.estimates = _array([e.estimate for e in entries], float)
            result.betas = _array([e.beta for e in entries], float)
            result.ccs = _array([e.cc for e in entries], float)
            result.counts = _array([e.count for e in entries], "uint64" if numpy else int)
        return result

    def sync(self, timeout: Optional[float] = None) -> None:
        """Returns once every batch applied so far is durable."""
        if self._stream is not None:
            self._stream.drain(self.client.timeout if timeout is None else timeout, durable=True)

    def close(self) -> None:
        """Closes the handle's stream (the client stays open)."""
        if self._stream is not None:
            self._stream.close(raise_errors=False)
            self._stream = None


@dataclasses.dataclass
class BatchResult:
    """What one batch did; delivered once per batch, in order."""
    batch_id: int
    seq: int
    table: str
    keys: List[int]
    error: Optional[CcbetaError] = None
    result_lost: bool = False  # applied, but its results went with a connection
    # Per pair, in order: numpy arrays (float64, uint64) where numpy is
    # installed, else lists. Empty for an error or a lost result.
    estimates: Sequence[float] = dataclasses.field(default_factory=list)
    betas: Sequence[float] = dataclasses.field(default_factory=list)
    ccs: Sequence[float] = dataclasses.field(default_factory=list)
    counts: Sequence[int] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class _Frame:
    batch_id: int
    table: str
    keys: List[int]
    values: List[float]
    future: concurrent.futures.Future = dataclasses.field(
        default_factory=concurrent.futures.Future)
    seq: int = 0
    delivered: bool = False
    awaiting: bool = False
    abandoned: bool = False


class UpdateStream:
    """The learner's side of the Update stream.

    Numbers batches, keeps each until the server reports it durable, and on a
    broken connection reopens the session, reads the server's last applied
    seq and resends what is above it: each batch is applied exactly once. A
    rejected batch (the server does not consume its seq) is reported, and the
    batches sent after it are renumbered and sent again.

    `add` and `add_batch` return the batch's Future: its BatchResult, or the
    CcbetaError the server refused it with. Errors also raise at `drain` and
    at `close` (whether or not `on_result` is given, which sees every
    result), so none goes unnoticed. Bounded in memory and time: `add`
    waits while `max_retained` batches, or `max_retained_bytes` bytes (16 a
    pair, plus the table's name; a batch is taken while less is kept),
    await durability, at most `timeout` seconds (a server that is gone:
    DEADLINE_EXCEEDED), never for ever. `table`: the one table the stream
    writes (OpenSession.table), required in a cluster.
    """

    def __init__(self, stub, producer_id: str,
                 on_result: Optional[Callable[[BatchResult], None]] = None,
                 ack_when_durable: bool = False, max_batch: int = 4096,
                 max_delay: float = 0.002, max_retained: int = 256,
                 initial_backoff: float = 0.02, max_backoff: float = 2.0,
                 timeout: float = 30.0, max_retained_bytes: int = 64 << 20,
                 table: str = ""):
        if not producer_id:
            raise ValueError("an UpdateStream needs a producer_id")
        if max_retained < 1 or max_retained_bytes < 1:
            raise ValueError("max_retained and max_retained_bytes must be at least 1")
        _check_text(producer_id, "the producer_id", 128)
        self._stub = stub
        # In a cluster (Client.update_stream): the stub of the node a moved
        # refusal names; None: such a refusal ends the stream.
        self._stub_for = None
        # And with seeds: where its table is now, when its node stops answering.
        self._relocate = None
        self._ended = None  # the RpcError the last connection ended with
        self._producer = producer_id
        self._table = table
        self._on_result = on_result or (lambda r: None)
        self._durable_mode = ack_when_durable
        self._max_batch = max_batch
        self._max_delay = max_delay
        self._max_retained = max_retained
        self._max_retained_bytes = max_retained_bytes
        self._backoff = (initial_backoff, max_backoff)
        self._timeout = timeout
        self._errors: List[CcbetaError] = []  # batches refused, not yet raised
        self._cv = threading.Condition()
        self._open = {}  # table -> (_Frame, opened at)
        self._unsent = collections.deque()
        self._sent: List[_Frame] = []
        self._next_id = 1
        self._next_seq = 1
        self._durable = 0
        self._closed = False
        self._failure: Optional[CcbetaError] = None  # the server's final refusal
        self._broken = False
        self._call = None
        self._callbacks = 0  # result callbacks running outside the lock
        self.reconnects = 0
        self._last_error = None  # the connection's last failure, for timeout messages
        self._max_seq: Optional[int] = None  # the highest seq numbered (None: never opened)
        self._callback_errors = 0
        self._callback_error: Optional[BaseException] = None  # on_result's first exception
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # --- the caller's side ---

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        # An exception on its way out is not hidden by a batch's error.
        self.close(raise_errors=exc_type is None)

    def _retained(self):
        return len(self._unsent) + sum(1 for f in self._sent if not f.abandoned)

    @property
    def retained(self) -> int:
        """Batches kept until the server reports them durable (the ones
        `add` is gathering not counted)."""
        with self._cv:
            return self._retained()

    @property
    def retained_bytes(self) -> int:
        """Bytes kept until durable: 16 a pair, plus the length of the
        table's name a batch, the pairs `add` is gathering included."""
        with self._cv:
            return self._retained_bytes()

    def _retained_bytes(self):
        frames = itertools.chain(self._unsent, (f for f in self._sent if not f.abandoned),
                                 (f for f, _ in self._open.values()))
        return sum(16 * len(f.keys) + len(f.table) for f in frames)

    def _wait_room(self):
        def room():
            return self._closed or (self._retained() < self._max_retained and
                                    self._retained_bytes() < self._max_retained_bytes)
        if not self._cv.wait_for(room, self._timeout):
            raise CcbetaError(grpc.StatusCode.DEADLINE_EXCEEDED,
                              f"{self._retained()} batches ({self._retained_bytes()} bytes) have "
                              f"waited {self._timeout} s for the server to make them durable "
                              f"(max_retained {self._max_retained}, max_retained_bytes "
                              f"{self._max_retained_bytes}){self._last()}: is it up?")
        self._raise_if_closed()

    def _last(self) -> str:
        """'; the connection's last error: ...' once the connection has failed."""
        e = self._last_error
        return f"; the connection's last error: {e.code().name}: {e.details()}" if e else ""

    def _raise_if_closed(self):
        if self._closed:
            if self._failure is not None:
                raise self._failure
            raise CcbetaError(grpc.StatusCode.FAILED_PRECONDITION, "the update stream is closed")

    def _close_batch(self, table):
        frame, _ = self._open.pop(table)
        self._unsent.append(frame)
        self._cv.notify_all()

    def add(self, table: str, key: int, value: float) -> concurrent.futures.Future:
        """Queues one (key, return) pair; pairs for one table within
        `max_delay` go in one batch. Returns that batch's Future."""
        _check_text(table, "the table name")
        (key,), (value,) = _check_keys([key]), _check_values([value])
        with self._cv:
            self._wait_room()
            if table not in self._open:
                self._open[table] = (_Frame(self._next_id, table, [], []), time.monotonic())
                self._next_id += 1
                self._cv.notify_all()  # the writer now waits at most max_delay
            frame = self._open[table][0]
            frame.keys.append(key)
            frame.values.append(value)
            if len(frame.keys) >= self._max_batch or self._max_delay <= 0:
                self._close_batch(table)
            return frame.future

    def add_batch(self, table: str, keys: Sequence[int],
                  values: Sequence[float]) -> concurrent.futures.Future:
        """Queues one batch, applied in order; returns its Future."""
        _check_text(table, "the table name")
        keys, values = _check_keys(keys), _check_values(values)
        if len(keys) != len(values):
            raise ValueError(f"{len(keys)} keys and {len(values)} values: one value per key")
        with self._cv:
            self._wait_room()
            if table in self._open:
                self._close_batch(table)
            frame = _Frame(self._next_id, table, keys, values)
            self._unsent.append(frame)
            self._next_id += 1
            self._cv.notify_all()
            return frame.future

    def flush(self) -> None:
        """Sends the pairs `add` has gathered without waiting for `max_delay`."""
        with self._cv:
            for table in list(self._open):
                self._close_batch(table)

    def drain(self, timeout: float = 30.0, durable: bool = False) -> None:
        """Waits until every batch has its result (and, with durable, is
        durable). Raises the first batch error since the last drain (a
        missing table, a value that is not finite), the stream's final
        refusal, or DEADLINE_EXCEEDED after `timeout` seconds."""
        self.flush()
        with self._cv:
            def drained():
                if self._closed:
                    return True
                if self._open or self._unsent or self._callbacks:
                    return False
                return all(f.abandoned or (f.delivered and not durable) for f in self._sent)
            if not self._cv.wait_for(drained, timeout):
                raise CcbetaError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                  f"update stream not drained after {timeout} s "
                                  f"({self._retained()} batches outstanding{self._last()})")
            if self._failure is not None:
                raise self._failure
            self._raise_errors()

    def _raise_errors(self):
        if self._callback_error is not None:
            e, self._callback_error = self._callback_error, None
            n, self._callback_errors = self._callback_errors, 0
            if n > 1:
                e.add_note(f"on_result raised {n - 1} more exceptions since the last drain")
            raise e
        if self._errors:
            first, n = self._errors[0], len(self._errors)
            self._errors.clear()
            if n == 1:
                raise first
            raise CcbetaError(first.code, f"{first.details} (and {n - 1} more batches refused)")

    def close(self, raise_errors: bool = True) -> None:
        """Stops the stream (what is not yet sent is dropped: drain first).
        Batches still without a result get CANCELLED at their futures; a batch
        error not yet raised by drain raises here."""
        with self._cv:
            self._closed = True
            if self._call is not None:
                self._call.cancel()
            self._cv.notify_all()
        self._thread.join()
        with self._cv:
            frames = list(self._sent) + list(self._unsent) + [f for f, _ in self._open.values()]
            for f in frames:
                if not f.future.done():
                    f.future.set_exception(self._failure or CcbetaError(
                        grpc.StatusCode.CANCELLED, "the stream closed before the batch's result"))
            if raise_errors:
                self._raise_errors()

    @property
    def durable_seq(self) -> int:
        with self._cv:
            return self._durable

    # --- the connection's side ---

    def _run(self):
        backoff = self._backoff[0]
        while True:
            with self._cv:
                if self._closed:
                    return
            started = time.monotonic()
            self._serve()
            with self._cv:
                if self._closed:
                    return
                self.reconnects += 1
                if time.monotonic() - started > 1.0:
                    backoff = self._backoff[0]
                self._cv.wait_for(lambda: self._closed, backoff)
            backoff = min(backoff * 2, self._backoff[1])
            # The node stopped answering (not a refusal naming where the
            # table is): where is it now? (A failover.)
            e = self._ended
            if (self._relocate is not None and self._table and e is not None and
                    _moved(e) is None and e.code() in _RELOCATE_AFTER):
                there = self._relocate(self._table)
                if there is not None:
                    self._stub = there

    def _trim(self):
        self._sent = [f for f in self._sent
                      if f.abandoned or f.awaiting or not f.delivered or f.seq > self._durable]

    def _serve(self):
        self._ended = None
        requests = queue.Queue()
        try:
            call = self._stub.Update(iter(requests.get, None))
        except ValueError:  # the channel was closed under the stream
            self._fail(CcbetaError(grpc.StatusCode.CANCELLED, "the client was closed"))
            return
        with self._cv:
            if self._closed:
                call.cancel()
                return
            self._call = call
        requests.put(pb.UpdateRequest(open=pb.OpenSession(producer_id=self._producer,
                                                          ack_when_durable=self._durable_mode,
                                                          table=self._table)))
        lost = []
        opened = False
        try:
            try:
                first = next(call)
            except grpc.RpcError as e:
                # Refused before the session opened: final errors stop the
                # stream (add and drain raise them), others are retried; in
                # a cluster, a table another node serves is followed there.
                if isinstance(e, grpc.Call) and self._follow(e):
                    return
                if e.code() in _FINAL_OPEN_ERRORS:
                    self._fail(CcbetaError(
                        e.code(), f"the server refused the update session: {e.details()}"))
                raise
            if first.WhichOneof("kind") != "opened":
                return
            opened = True
            self._last_error = None
            last = first.opened.last_applied_seq
            if self._max_seq is None:
                self._max_seq = last  # the first open: what came before is the producer's past
            elif last > self._max_seq:
                # The server applied seqs this stream never sent: another
                # session used the producer id while this one was
                # disconnected. Taking its batches for ours would report as
                # applied what never was.
                self._fail(CcbetaError(grpc.StatusCode.ABORTED, (
                    f"another session used producer {self._producer!r} while this stream was "
                    f"disconnected (the server has applied up to seq {last}, this stream sent up "
                    f"to {self._max_seq}): one session per producer id")))
                return
            with self._cv:
                self._durable = max(self._durable, first.durable_seq)
                for f in self._sent:
                    f.awaiting = False
                    if f.seq <= last and not f.delivered:
                        f.delivered = True
                        lost.append((BatchResult(f.batch_id, f.seq, f.table, f.keys,
                                                 result_lost=True), f.future))
                expected = last + 1
                for f in self._sent:
                    if f.seq > last:
                        f.seq = expected
                        expected += 1
                self._next_seq = last + 1
                self._broken = False
                self._trim()
                self._callbacks += 1 if lost else 0
                self._cv.notify_all()
            self._deliver(lost)
            writer = threading.Thread(target=self._write, args=(requests,), daemon=True)
            writer.start()
            try:
                for response in call:
                    self._handle(response)
            finally:
                with self._cv:
                    self._broken = True
                    self._cv.notify_all()
                writer.join()
        except grpc.RpcError as e:
            if isinstance(e, grpc.Call):
                self._last_error = e
                self._ended = e
            if isinstance(e, grpc.Call) and self._follow(e):
                pass  # resumed on the table's primary, as after any reconnect
            elif (opened and isinstance(e, grpc.Call) and
                    e.code() == grpc.StatusCode.RESOURCE_EXHAUSTED):
                self._refuse_oversized(e.details())
            elif opened and isinstance(e, grpc.Call) and e.code() in _FINAL_AFTER_OPEN:
                self._fail(CcbetaError(e.code(), (
                    f"another update session took over producer {self._producer!r} "
                    f"({e.details()}): one session per producer id"
                    if e.code() == grpc.StatusCode.ABORTED else
                    f"the server ended the update session: {e.details()}")))
        finally:
            requests.put(None)
            call.cancel()
            with self._cv:
                self._call = None
                self._sent = [f for f in self._sent if not f.abandoned]
                for f in self._sent:
                    f.awaiting = False
                self._cv.notify_all()

    def _follow(self, e: grpc.RpcError) -> bool:
        """Whether `e` is a moved refusal (ccbeta.proto, "Clusters") this
        stream follows: the next connection goes to the table's primary
        (while it is not live, here again), where the session resumes as
        after any reconnect: sessions name their table, so their seqs are
        the table's, and the primary holds them."""
        moved = _moved(e) if self._stub_for is not None else None
        if moved is None:
            return False
        if moved.primary_address:
            self._stub = self._stub_for(moved.primary_address)
        return True

    def _fail(self, error: CcbetaError) -> None:
        """Stops the stream for good: add and drain raise `error`, and every
        batch without a result gets it at its future now."""
        with self._cv:
            self._failure = error
            self._closed = True
            frames = list(self._sent) + list(self._unsent) + [f for f, _ in self._open.values()]
            self._cv.notify_all()
        for f in frames:
            if not f.future.done():
                f.future.set_exception(error)

    def _refuse_oversized(self, details):
        """A message over the server's (or this client's) size limit ended
        the session. Sent again it would end every session; it is refused
        instead, its seq unused."""
        with self._cv:
            frame = _oversized([f for f in self._sent if f.awaiting and not f.abandoned],
                               details)
            if frame is None:
                return
            self._sent.remove(frame)
            error = CcbetaError(grpc.StatusCode.RESOURCE_EXHAUSTED,
                                f"a batch of {len(frame.keys)} pairs is larger than a message may "
                                f"be ({details}): send it in parts")
            self._errors.append(error)
            self._callbacks += 1
        self._deliver([(BatchResult(frame.batch_id, 0, frame.table, frame.keys, error=error),
                        frame.future)])

    def _write(self, requests):
        while True:
            with self._cv:
                def ready():
                    return (self._closed or self._broken or self._unsent or
                            any(not f.awaiting and not f.abandoned and f.seq >= self._next_seq
                                for f in self._sent))
                # Woken by every change (then the loop looks again); a timeout
                # only while add() gathers pairs, so that they leave in time.
                if not ready():
                    self._cv.wait(self._max_delay if self._open else None)
                if self._closed or self._broken:
                    return
                now = time.monotonic()
                for table, (_, at) in list(self._open.items()):
                    if now - at >= self._max_delay:
                        self._close_batch(table)
                frame = next((f for f in self._sent if not f.awaiting and not f.abandoned and
                              f.seq == self._next_seq), None)
                if frame is None and self._unsent:
                    frame = self._unsent.popleft()
                    frame.seq = self._next_seq
                    self._max_seq = max(self._max_seq, frame.seq)
                    self._sent.append(frame)
                if frame is None:
                    continue
                self._next_seq += 1
                frame.awaiting = True
                request = pb.UpdateRequest(batch=pb.UpdateBatch(
                    seq=frame.seq, table=frame.table, keys=frame.keys, values=frame.values))
            requests.put(request)

    def _handle(self, response):
        results = []
        with self._cv:
            if response.WhichOneof("kind") == "result":
                br = response.result
                frame = next((f for f in self._sent if f.awaiting), None)
                if frame is None:
                    raise grpc.RpcError()  # a reply we never asked for: reconnect
                if frame.abandoned:
                    self._sent.remove(frame)
                elif br.error_code != 0:
                    error = CcbetaError(_code(br.error_code), br.error_message)
                    self._errors.append(error)
                    results.append((BatchResult(frame.batch_id, 0, frame.table, frame.keys,
                                                error=error), frame.future))
                    # The rejected seq was not consumed: the batches sent after it
                    # will be answered with gap errors; resend them renumbered.
                    index = self._sent.index(frame)
                    self._sent.pop(index)
                    again = []
                    for f in self._sent[index:]:
                        if f.awaiting and not f.abandoned:
                            again.append(_Frame(f.batch_id, f.table, f.keys, f.values,
                                                future=f.future))
                            f.abandoned = True
                    self._unsent.extendleft(reversed(again))
                    self._next_seq = frame.seq
                else:
                    frame.awaiting = False
                    if not frame.delivered:
                        frame.delivered = True
                        results.append((BatchResult(
                            frame.batch_id, frame.seq, frame.table, frame.keys,
                            result_lost=br.duplicate, estimates=_array(br.estimates, float),
                            betas=_array(br.betas, float), ccs=_array(br.ccs, float),
                            counts=_array(br.counts, "uint64" if numpy else int)),
                            frame.future))
            self._durable = max(self._durable, response.durable_seq)
            self._trim()
            self._callbacks += 1 if results else 0
            self._cv.notify_all()
        self._deliver(results)

    def _deliver(self, results):
        """Runs the callbacks and resolves the futures outside the lock; drain
        waits until they are done. `results` are (BatchResult, Future) pairs.

        The caller counted them in `_callbacks` (once, if any) under the lock."""
        if not results:
            return
        for r, future in results:
            try:
                self._on_result(r)
            except Exception as e:  # the stream goes on; drain and close raise it
                with self._cv:
                    self._callback_errors += 1
                    if self._callback_error is None:
                        self._callback_error = e
            finally:
                if not future.done():
                    if r.error is not None:
                        future.set_exception(r.error)
                    else:
                        future.set_result(r)
        with self._cv:
            self._callbacks -= 1
            self._cv.notify_all()


def _request_size(frame: _Frame) -> int:
    """The bytes of the UpdateRequest that carries `frame`."""
    return pb.UpdateRequest(batch=pb.UpdateBatch(seq=frame.seq, table=frame.table,
                                                 keys=frame.keys,
                                                 values=frame.values)).ByteSize()


def _oversized(awaiting: List[_Frame], details: str) -> Optional[_Frame]:
    """Which unanswered batch a size error was about: the first larger than
    the limit gRPC names ("larger than max (N vs. LIMIT)"), else the largest.
    Not simply the oldest: a small batch sent before it may be unanswered yet."""
    if not awaiting:
        return None
    m = re.search(r"\(\d+ vs\. (\d+)\)", details or "")
    if m:
        over = next((f for f in awaiting if _request_size(f) > int(m.group(1))), None)
        if over is not None:
            return over
    return max(awaiting, key=_request_size)


def _code(value: int):
    """The grpc.StatusCode whose number is `value`."""
    for code in grpc.StatusCode:
        if code.value[0] == value:
            return code
    return grpc.StatusCode.UNKNOWN

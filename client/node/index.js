'use strict';
// The ccbeta client for Node.js: typed calls, table handles with a lockstep
// apply, and the exactly-once update stream. The API is in
// proto/ccbeta/v1/ccbeta.proto, loaded at run time with @grpc/proto-loader;
// the types are in index.d.ts and the guide in docs/API.md.

const fs = require('node:fs');
const path = require('node:path');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

const VERSION = require('./package.json').version;

// The packaged copy (npm pack copies it in), else the repository's.
function protoRoot() {
  for (const dir of [path.join(__dirname, 'proto'), path.join(__dirname, '..', '..', 'proto')]) {
    if (fs.existsSync(path.join(dir, 'ccbeta', 'v1', 'ccbeta.proto'))) return dir;
  }
  throw new Error('ccbeta: proto/ccbeta/v1/ccbeta.proto not found beside the package');
}

const definition = protoLoader.loadSync('ccbeta/v1/ccbeta.proto', {
  includeDirs: [protoRoot()],
  keepCase: false, // producer_id is producerId, as JavaScript names things
  longs: Number, // uint64 as numbers: keys, counts and seqs stay below 2**53
  enums: String,
  defaults: true,
  oneofs: true,
});
const v1 = grpc.loadPackageDefinition(definition).ccbeta.v1;

/**
 * A failed call: `code` is the gRPC status number, `codeName` its name. In
 * a cluster, a call about a table another node serves has `moved`: that
 * table's TableLocation ({table, primaryNode, primaryAddress, ...}).
 */
class CcbetaError extends Error {
  constructor(code, details, moved = null) {
    const codeName = statusName(code);
    super(`${codeName}: ${details}`);
    this.name = 'CcbetaError';
    this.code = code;
    this.codeName = codeName;
    this.details = details;
    this.moved = moved;
  }
}

const TableLocation = v1.TableLocation;

// The moved trailer of a refusal (ccbeta.proto, "Clusters"), decoded, or null.
function movedOf(err) {
  const values = err && err.metadata ? err.metadata.get('ccbeta-moved-bin') : [];
  if (values.length === 0) return null;
  try {
    return TableLocation.deserialize(values[0]);
  } catch {
    return null; // not ours to trust: as if none
  }
}

function statusName(code) {
  return Object.keys(grpc.status).find((k) => grpc.status[k] === code) || `CODE_${code}`;
}

function fromGrpc(err) {
  if (err instanceof CcbetaError) return err;
  return new CcbetaError(err.code === undefined ? grpc.status.UNKNOWN : err.code,
      err.details || err.message, movedOf(err));
}

const MAX_HOPS = 3; // a call follows a moved table at most this many times
// The nodes a client keeps to ask where a table went (the target and the
// seeds always), and the longest address it keeps.
const MAX_KNOWN_NODES = 64;
const MAX_KNOWN_ADDRESS = 1024;
// How a connection ends when its node stopped answering: a stream whose
// client knows other nodes then asks where its table is.
const RELOCATE_AFTER = new Set([grpc.status.UNAVAILABLE, grpc.status.DEADLINE_EXCEEDED,
  grpc.status.CANCELLED]);

const MAX_KEY = (1n << 64n) - 1n;

// The keys as numbers (or decimal strings past 2**53), or a TypeError or
// RangeError naming the bad one. Checked at the call, never in the stream.
function checkKeys(keys, what = 'key') {
  if (keys == null || typeof keys[Symbol.iterator] !== 'function' || typeof keys === 'string') {
    throw new TypeError(`${what}s must be an array (or typed array) of integers`);
  }
  const out = [];
  let i = 0;
  for (const k of keys) {
    if (typeof k === 'bigint') {
      if (k < 0n || k > MAX_KEY) throw new RangeError(`${what} at index ${i} is ${k}: keys are from 0 to 2**64 - 1`);
      out.push(k <= BigInt(Number.MAX_SAFE_INTEGER) ? Number(k) : k.toString());
    } else if (typeof k === 'number' && Number.isInteger(k)) {
      if (k < 0) throw new RangeError(`${what} at index ${i} is ${k}: keys are from 0 to 2**64 - 1`);
      if (!Number.isSafeInteger(k)) {
        throw new RangeError(`${what} at index ${i} is ${k}: past 2**53 a number is not exact; pass a BigInt`);
      }
      out.push(k);
    } else {
      throw new TypeError(`${what} at index ${i} is ${String(k)} (${typeof k}): ` + (what === 'key'
        ? 'keys are integers (a flat index: state * actions + action)' : 'a whole number'));
    }
    i++;
  }
  return out;
}

// A string field: a JavaScript string that is valid Unicode (a lone
// surrogate cannot be sent as UTF-8: the server ended the whole stream).
function checkText(value, what, maxBytes = Infinity) {
  if (typeof value !== 'string') throw new TypeError(`${what} is ${String(value)} (${typeof value}): a string`);
  if (!value.isWellFormed()) throw new TypeError(`${what} has a lone surrogate: not valid Unicode`);
  const bytes = Buffer.byteLength(value);
  if (bytes > maxBytes) throw new RangeError(`${what} is ${bytes} bytes of UTF-8: at most ${maxBytes}`);
  return value;
}

// A whole number in [min, max] (uint32 fields and the like).
function checkWhole(value, what, min, max) {
  if (typeof value !== 'number' || !Number.isInteger(value) || value < min || value > max) {
    throw new RangeError(`${what} is ${String(value)}: a whole number from ${min} to ${max}`);
  }
  return value;
}

function checkValues(values) {
  if (values == null || typeof values[Symbol.iterator] !== 'function' || typeof values === 'string') {
    throw new TypeError('values must be an array (or typed array) of numbers');
  }
  const out = [];
  let i = 0;
  for (const v of values) {
    if (typeof v !== 'number') {
      throw new TypeError(`value at index ${i} is ${String(v)} (${typeof v}): values are numbers`);
    }
    out.push(v); // NaN and infinities are the server's to refuse, naming the index
    i++;
  }
  return out;
}

// --- rules ---

// The descriptors proto-loader gives name fields in camelCase.
const ruleType = definition['ccbeta.v1.Rule'].type;
const REQUIRED = { fixed: ['beta'] };
const ENUM_VALUES = {
  normalisation: { sign: 'NORMALISATION_SIGN', raw: 'NORMALISATION_RAW' },
  weighting: { cc: 'WEIGHTING_CC', cc2: 'WEIGHTING_CC2' },
};

function camel(name) {
  return name.replace(/_([a-z0-9])/g, (_, c) => c.toUpperCase());
}

function snake(name) {
  return name.replace(/[A-Z]/g, (c) => `_${c.toLowerCase()}`);
}

// The rules by their names in the API (and docs/RULES.md): ccbeta, fixed, ...
const RULES = ruleType.field.map((f) => snake(f.name));

/**
 * Any rule of the API by name, its parameters by name (camelCase or
 * snake_case); unset ones take their defaults (docs/RULES.md). Ranges are
 * the server's to check. rule('ccbeta', {k: 0.9}), rule('fixed', {beta: 0.1}).
 */
function rule(kind, params = {}) {
  const field = RULES.includes(kind) ? ruleType.field.find((f) => f.name === camel(kind)) : null;
  if (!field) throw new RangeError(`unknown rule ${JSON.stringify(kind)}; the rules are ${RULES.join(', ')}`);
  const message = definition[`ccbeta.v1.${field.typeName.replace(/^\.?(ccbeta\.v1\.)?/, '')}`].type;
  const known = message.field.map((f) => f.name);
  const missing = (REQUIRED[kind] || []).filter((n) => !(n in params));
  if (missing.length) {
    throw new RangeError(`${kind} needs ${missing.join(', ')} (e.g. rule('${kind}', {${missing[0]}: 0.1}))`);
  }
  const out = {};
  for (const [name, value] of Object.entries(params)) {
    const key = camel(name);
    if (!known.includes(key)) {
      throw new RangeError(`${kind} has no parameter ${JSON.stringify(name)}; it has ${known.join(', ') || 'none'}`);
    }
    if (key in ENUM_VALUES) {
      const e = ENUM_VALUES[key][value] || (Object.values(ENUM_VALUES[key]).includes(value) ? value : null);
      if (!e) throw new RangeError(`${kind} ${key} is one of ${Object.keys(ENUM_VALUES[key]).join(', ')}`);
      out[key] = e;
    } else if (typeof value !== 'number') {
      throw new TypeError(`${kind} ${key} is ${String(value)} (${typeof value}): a number`);
    } else {
      out[key] = value;
    }
  }
  return { [field.name]: out };
}

// A rule as rule() makes it: one known rule, its parameters an object.
function checkRule(r) {
  const kinds = typeof r === 'object' ? Object.keys(r) : [];
  const known = ruleType.field.map((f) => f.name);
  if (r === null || kinds.length !== 1 || !known.includes(kinds[0]) || typeof r[kinds[0]] !== 'object' ||
      r[kinds[0]] === null) {
    throw new TypeError(`the rule is ${JSON.stringify(r)}: make it with rule(name, params); the rules are ${RULES.join(', ')}`);
  }
  return rule(snake(kinds[0]), r[kinds[0]]); // its parameters checked as rule() checks them
}

// --- the client ---

function readPem(source) {
  if (source == null) return null;
  return Buffer.isBuffer(source) ? source : fs.readFileSync(source);
}

function tokenInterceptor(token) {
  return (options, nextCall) => new grpc.InterceptingCall(nextCall(options), {
    start(metadata, listener, next) {
      metadata.set('authorization', `Bearer ${token}`);
      next(metadata, listener);
    },
  });
}

function deadline(ms) {
  return ms === 0 || ms === Infinity ? Infinity : Date.now() + ms;
}

class Client {
  /**
   * `target` is host:port or unix:PATH. Options: timeoutMs (each call's
   * deadline, default 30000), token (sent as a bearer token; ccbetad
   * --tokens), tls (true for the system's CAs, or {ca, cert, key,
   * serverName}: PEM file paths or Buffers), seeds (in a cluster, other
   * nodes' addresses: when the node serving an update stream's table stops
   * answering, as when it died and the table failed over, the stream asks
   * the target, the seeds and the live nodes they name where the table is
   * now, and resumes there), keepaliveMs and keepaliveTimeoutMs (while a
   * call is under way, a ping after keepaliveMs without a frame, and the
   * connection given up when it goes unanswered: default 10000 and 5000;
   * 0: no pings).
   */
  constructor(target, options = {}) {
    const {
      timeoutMs = 30000, token = null, tls = null, seeds = [], keepaliveMs = 10000,
      keepaliveTimeoutMs = 5000,
    } = options;
    const channelOptions = {
      'grpc.primary_user_agent': `ccbeta-node/${VERSION}`,
      'grpc.initial_reconnect_backoff_ms': 100,
      'grpc.max_reconnect_backoff_ms': 2000,
      // The server's replies go up to its --max_message_bytes (16 MiB by default).
      'grpc.max_receive_message_length': 64 << 20,
      'grpc.max_send_message_length': 64 << 20,
    };
    if (keepaliveMs > 0) {
      channelOptions['grpc.keepalive_time_ms'] = Math.max(1000, keepaliveMs);
      channelOptions['grpc.keepalive_timeout_ms'] = Math.max(1, keepaliveTimeoutMs);
      channelOptions['grpc.http2.max_pings_without_data'] = 0;
    }
    let credentials;
    if (tls) {
      const t = tls === true ? {} : tls;
      if ((t.cert == null) !== (t.key == null)) throw new TypeError('tls.cert and tls.key go together');
      credentials = grpc.credentials.createSsl(readPem(t.ca), readPem(t.key), readPem(t.cert));
      if (t.serverName) channelOptions['grpc.ssl_target_name_override'] = t.serverName;
    } else {
      credentials = grpc.credentials.createInsecure();
    }
    if (token) channelOptions.interceptors = [tokenInterceptor(token)];
    this.timeoutMs = timeoutMs;
    // In a cluster, a call refused because another node serves its table is
    // made again there (at most 3 times), over a channel opened with these
    // same options and kept; false: the CcbetaError, `moved` set, is thrown.
    this.followMoved = options.followMoved !== false;
    this._open = (to) => new v1.Estimators(to, credentials, channelOptions);
    this._nodes = new Map(); // address -> stub, of moved calls
    // The nodes a stream asks where its table went: the target, the seeds,
    // and the live nodes their answers name.
    this._known = [...new Set([target, ...seeds])];
    this._stub = this._open(target);
    this._streams = new Set();
    this._calls = new Set();
    this._closed = false;
  }

  /** Closes every stream opened from this client, then the channel. */
  async close() {
    this._closed = true;
    const closed = new CcbetaError(grpc.status.CANCELLED, 'the client is closed');
    for (const s of this._streams) s._failure = s._failure || closed;
    await Promise.allSettled([...this._streams].map((s) => s.close({ throwErrors: false })));
    for (const call of this._calls) call.cancel(); // open scans and watches end
    this._stub.close();
    for (const stub of this._nodes.values()) stub.close();
  }

  // The stub of the node at `address` (a moved call's), opened once.
  _stubFor(address) {
    if (!this._nodes.has(address)) this._nodes.set(address, this._open(address));
    return this._nodes.get(address);
  }

  /**
   * The nodes this client asks where a table went when its node stops
   * answering (see `seeds`), in the order it asks them.
   */
  knownNodes() {
    return [...this._known];
  }

  // The stub of `table`'s primary, asked of the nodes this client knows
  // (Locate, at most 2 s each and timeoutMs in all), or null when none
  // names a live one.
  async _relocate(table) {
    const end = Date.now() + this.timeoutMs;
    for (const address of [...this._known]) {
      const left = end - Date.now();
      if (left <= 0) break;
      let found;
      try {
        found = await new Promise((resolve, reject) => {
          this._stubFor(address).Locate({ tables: [table] },
            { deadline: deadline(Math.min(left, 2000)) },
            (err, response) => (err ? reject(err) : resolve(response)));
        });
      } catch (err) {
        continue;
      }
      for (const node of found.nodes) {
        // Bounded: a node's answer is no reason to keep, or ask, without end.
        if (node.address && node.address.length <= MAX_KNOWN_ADDRESS && this._known.length < MAX_KNOWN_NODES &&
            !this._known.includes(node.address)) {
          this._known.push(node.address);
        }
      }
      if (found.locations.length === 1 && found.locations[0].primaryAddress) {
        return this._stubFor(found.locations[0].primaryAddress);
      }
    }
    return null;
  }

  // The stub of the first node this client knows, other than the target,
  // that answers (Locate, at most 2 s each and timeoutMs in all); null for
  // none.
  async _anyOther() {
    const end = Date.now() + this.timeoutMs;
    for (const address of this._known.slice(1)) {
      const left = end - Date.now();
      if (left <= 0) break;
      const stub = this._stubFor(address);
      try {
        await new Promise((resolve, reject) => {
          stub.Locate({}, { deadline: deadline(Math.min(left, 2000)) },
            (err, response) => (err ? reject(err) : resolve(response)));
        });
        return stub;
      } catch (err) {
        continue;
      }
    }
    return null;
  }

  // Whether `err` says the node did not answer (not a refusal), with
  // another node to ask.
  _unanswered(err) {
    return this._known.length > 1 && !err.moved && [grpc.status.UNAVAILABLE,
      grpc.status.DEADLINE_EXCEEDED, grpc.status.CANCELLED].includes(err.code) && !this._closed;
  }

  // One call; when its node does not answer, once again where `table` is
  // served (Locate of the known nodes) or, `anyNode`, on the first other
  // node that answers.
  async _unary(method, request, timeoutMs = this.timeoutMs, where = {}) {
    return this._reach((stub) => this._callOn(stub, method, request, timeoutMs), timeoutMs, where);
  }

  // `once(stub)` (a promise) on the target, following refusals to the
  // table's primary; when the node does not answer, once again where
  // `table` is served or, `anyNode`, on the first other node that answers;
  // while no node serves `table` (a failover or a move), again within
  // `timeoutMs`.
  async _reach(once, timeoutMs, { table = null, anyNode = false } = {}) {
    let failed;
    try {
      return await this._follow(once, this._stub);
    } catch (err) {
      failed = err;
    }
    if ((table !== null || anyNode) && this._unanswered(failed)) {
      const there = anyNode ? await this._anyOther() : await this._relocate(table);
      if (there) {
        try {
          return await this._follow(once, there);
        } catch (err) {
          failed = err;
        }
      }
    }
    if (table === null) throw failed;
    return this._whileBetweenPrimaries(failed, table, timeoutMs, (stub) => this._follow(once, stub));
  }

  // While `err` says no node serves `table` at the moment (UNAVAILABLE with
  // the moved trailer and no address: a failover or a move under way),
  // `call` again where Locate says, backing off from 50 ms to 500 ms, for
  // at most `timeoutMs`; else throws the last error.
  async _whileBetweenPrimaries(err, table, timeoutMs, call) {
    const giveUp = Date.now() + timeoutMs;
    let delay = 50;
    while (err.code === grpc.status.UNAVAILABLE && err.moved && !err.moved.primaryAddress &&
           !this._closed && Date.now() + delay < giveUp) {
      await new Promise((resolve) => setTimeout(resolve, delay));
      delay = Math.min(2 * delay, 500);
      try {
        return await call((await this._relocate(table)) || this._stub);
      } catch (again) {
        err = again;
      }
    }
    throw err;
  }

  // `once(stub)` on `from` and, while it is refused because another node
  // serves the table (and followMoved), again there, at most MAX_HOPS times.
  async _follow(once, from) {
    let stub = from;
    for (let hop = 0; ; ++hop) {
      try {
        return await once(stub);
      } catch (err) {
        const moved = err.moved;
        if (!moved || !moved.primaryAddress || !this.followMoved || hop === MAX_HOPS) throw err;
        stub = this._stubFor(moved.primaryAddress);
      }
    }
  }

  // One unary call on `stub`.
  _callOn(stub, method, request, timeoutMs) {
    return new Promise((resolve, reject) => {
      if (this._closed) {
        reject(new CcbetaError(grpc.status.CANCELLED, 'the client is closed'));
        return;
      }
      stub[method](request, { deadline: deadline(timeoutMs) }, (err, response) => {
        if (err) reject(fromGrpc(err));
        else resolve(response);
      });
    });
  }

  /**
   * Where tables are served ({locations, nodes}: each location with its
   * primary node and address, the cluster's live nodes); every table when
   * `tables` is empty. A server alone answers for its own tables.
   */
  locate(tables = []) {
    return this._unary('Locate', { tables: tables.map((t) => checkText(t, 'a table name')) }, this.timeoutMs,
      { anyNode: true });
  }

  // A server stream on `stub` (the target's by default), cancelled when the
  // client closes.
  _serverStream(method, request, options, stub = this._stub) {
    if (this._closed) throw new CcbetaError(grpc.status.CANCELLED, 'the client is closed');
    const call = stub[method](request, options);
    this._calls.add(call);
    call.on('close', () => this._calls.delete(call));
    return call;
  }

  // A server stream on `stub` once its first message (or its end) has
  // come: {call, pages, first}. A refusal before it rejects, so that the
  // stream can be opened again elsewhere having yielded nothing twice.
  async _openedStream(stub, method, request, options) {
    const call = this._serverStream(method, request, options, stub);
    const pages = call[Symbol.asyncIterator]();
    try {
      return { call, pages, first: await pages.next() };
    } catch (err) {
      call.cancel();
      throw fromGrpc(err);
    }
  }

  /** The server's version, git revision and uptime. */
  serverInfo() {
    return this._unary('GetServerInfo', {});
  }

  /**
   * Creates table `name` of `shape` ([1024, 4]: 1024 states, 4 actions).
   * Options: rule (rule(...); unset: ccBeta with the paper's settings),
   * initialEstimate, description. The same configuration again returns the
   * table; another is ALREADY_EXISTS naming what differs.
   */
  async createTable(name, shape, options) {
    const { rule: r = null, initialEstimate = 0, description = '' } = options ?? {};
    const dims = checkKeys(shape, 'dimension');
    dims.forEach((d, i) => checkWhole(d, `dimension ${i}`, 0, 2 ** 32 - 1)); // 0: the server's to refuse
    if (typeof initialEstimate !== 'number') {
      throw new TypeError(`initialEstimate is ${String(initialEstimate)} (${typeof initialEstimate}): a number`);
    }
    const table = { name: checkText(name, 'the table name'), shape: dims, initialEstimate,
      description: checkText(description, 'the description') };
    if (r) table.rule = checkRule(r);
    return this._unary('CreateTable', { table }, this.timeoutMs, { anyNode: true });
  }

  async getTable(name) {
    return this._unary('GetTable', { name: checkText(name, 'the table name') }, this.timeoutMs, { table: name });
  }

  async listTables() {
    return (await this._unary('ListTables', {})).tables;
  }

  async deleteTable(name) {
    await this._unary('DeleteTable', { name: checkText(name, 'the table name') }, this.timeoutMs, { table: name });
  }

  async resetTable(name) {
    return this._unary('ResetTable', { name: checkText(name, 'the table name') }, this.timeoutMs, { table: name });
  }

  /** The entries of `keys`, in order: {key, estimate, beta, cc, count, variance, ruleState}. */
  async lookup(table, keys) {
    return (await this._unary('Lookup', { table: checkText(table, 'the table name'), keys: checkKeys(keys) },
      this.timeoutMs, { table })).entries;
  }

  /** Every entry from `startKey` in key order, `limit` at most (0: all), page by page. */
  async *scan(table, options = {}) {
    const { startKey = 0, limit = 0, timeoutMs = this.timeoutMs } = options;
    const request = { table: checkText(table, 'the table name'), startKey: checkKeys([startKey], 'startKey')[0],
      limit: checkWhole(limit, 'limit', 0, Number.MAX_SAFE_INTEGER) };
    // Followed to the table's primary, asked of the seeds, or waited for
    // between primaries, as a unary call about the table is: before its
    // first page, so none is yielded twice.
    const { call, pages, first } = await this._reach(
      (stub) => this._openedStream(stub, 'Scan', request, { deadline: deadline(timeoutMs) }),
      timeoutMs, { table });
    try {
      for (let page = first; !page.done; page = await pages.next()) yield* page.value.entries;
    } catch (err) {
      throw fromGrpc(err);
    } finally {
      call.cancel();
    }
  }

  /**
   * The watched entries (all when `keys` is empty): first their state,
   * then at most every `minIntervalMs` those that changed. Yields one array
   * of entries per update (a large one arrives in parts and is joined).
   * Runs until the loop breaks; throws NOT_FOUND if the table is deleted.
   */
  async *watch(table, options = {}) {
    const { keys = [], minIntervalMs = 0 } = options;
    const call = this._serverStream('Watch', { table: checkText(table, 'the table name'), keys: checkKeys(keys),
      minIntervalMs: checkWhole(minIntervalMs, 'minIntervalMs', 0, 2 ** 32 - 1) });
    let update = [];
    try {
      for await (const response of call) {
        update = update.concat(response.entries);
        if (!response.more) {
          const whole = update;
          update = [];
          yield whole;
        }
      }
    } catch (err) {
      if (this._closed && err.code === grpc.status.CANCELLED) return; // client.close() ends it
      throw fromGrpc(err);
    } finally {
      call.cancel();
    }
  }

  /**
   * Waits until what the server received from `producerId` is durable; its
   * durable seq (in a cluster, its seq for `table`, which is then required).
   */
  async sync(producerId = '', table = '') {
    return (await this._unary('Sync', { producerId, table })).durableSeq;
  }

  /**
   * Moves `table`'s primary to node `node` of its cluster (MoveTable in
   * ccbeta.proto; give a timeoutMs long enough for the table to be
   * copied): its new location.
   */
  moveTable(table, node, timeoutMs = this.timeoutMs) {
    const request = { table: checkText(table, 'the table name'), node: checkText(node, 'the node id') };
    return this._unary('MoveTable', request, timeoutMs, { table });
  }

  /**
   * Drains node `node` of the cluster, or ends its draining (`undo`;
   * DrainNode in ccbeta.proto): resolves once the mark is in etcd; its
   * tables then move away (follow with locate(): `nodes[].draining`).
   */
  async drainNode(node, undo = false) {
    const drained = await this._unary('DrainNode', { node: checkText(node, 'the node id'), undo: Boolean(undo) },
      this.timeoutMs, { anyNode: true });
    return drained.wasDraining;
  }

  /** An online, consistent copy in the server's --backup_dir; its size in bytes. */
  async backup(file) {
    return (await this._unary('Backup', { path: file })).bytes;
  }

  /** Writes entries back as a scan returned them (ruleState included); how many. */
  async restore(table, entries) {
    return (await this._unary('Restore', { table, entries }, this.timeoutMs, { table })).restored;
  }

  /** A handle on one table; `producerId` (stable across restarts) enables apply. */
  table(name, options = {}) {
    return new Table(this, name, options);
  }

  /**
   * An exactly-once stream of updates under `producerId`: keep it stable
   * across restarts, it is how the server knows what it applied.
   */
  updateStream(producerId, options = {}) {
    if (this._closed) throw new CcbetaError(grpc.status.CANCELLED, 'the client is closed');
    const stream = new UpdateStream(this, producerId, options);
    this._streams.add(stream);
    stream._onClose = () => this._streams.delete(stream);
    return stream;
  }
}

// --- a table ---

class Table {
  constructor(client, name, options) {
    this.client = client;
    this.name = name;
    this._producerId = options.producerId || null;
    this._stream = null;
  }

  get() { return this.client.getTable(this.name); }
  lookup(keys) { return this.client.lookup(this.name, keys); }
  scan(options) { return this.client.scan(this.name, options); }
  watch(options) { return this.client.watch(this.name, options); }
  restore(entries) { return this.client.restore(this.name, entries); }
  reset() { return this.client.resetTable(this.name); }

  /**
   * Lockstep: applies one batch and resolves to what it did, per pair:
   * {seq, estimates, betas, ccs, counts, resultLost}. Exactly once across
   * reconnects and restarts; a batch whose result went with a connection is
   * read back (per key: a key listed twice gets its final state twice).
   * DEADLINE_EXCEEDED after the client's timeoutMs: the batch is kept and
   * applied once when the server is back, so do not send it again.
   */
  async apply(keys, values) {
    if (!this._producerId) throw new TypeError(`table(${JSON.stringify(this.name)}) needs a producerId to apply`);
    if (!this._stream) {
      this._stream = this.client.updateStream(this._producerId, { maxDelayMs: 0, table: this.name });
    }
    if (this._stream.full) await this._stream.room(); // applied batches wait to be durable
    const result = await withDeadline(this._stream.addBatch(this.name, keys, values), this.client.timeoutMs,
        () => `no result after ${this.client.timeoutMs} ms${this._stream.lastError()}; the batch is kept and ` +
            'applied once when the server is back');
    if (!result.resultLost) return result;
    const entries = await this.lookup(result.keys);
    return Object.assign(result, {
      estimates: entries.map((e) => e.estimate),
      betas: entries.map((e) => e.beta),
      ccs: entries.map((e) => e.cc),
      counts: entries.map((e) => e.count),
    });
  }

  /** Waits until every batch applied so far is durable. */
  async sync() {
    if (this._stream) await this._stream.drain({ durable: true, timeoutMs: this.client.timeoutMs });
  }

  /** Closes the handle's stream (the client stays open). */
  async close() {
    if (this._stream) await this._stream.close();
    this._stream = null;
  }
}

// `promise`, or DEADLINE_EXCEEDED with `message()` after `ms` (0: no deadline).
function withDeadline(promise, ms, message) {
  if (!ms || ms === Infinity) return promise;
  let timer;
  const late = new Promise((_, reject) => {
    timer = setTimeout(() => reject(new CcbetaError(grpc.status.DEADLINE_EXCEEDED, message())), ms);
  });
  return Promise.race([promise, late]).finally(() => clearTimeout(timer));
}

// --- the update stream ---

// Refusals at session open that retrying cannot get past.
const FINAL_OPEN = new Set([grpc.status.PERMISSION_DENIED, grpc.status.UNAUTHENTICATED,
  grpc.status.INVALID_ARGUMENT, grpc.status.FAILED_PRECONDITION, grpc.status.UNIMPLEMENTED]);
// Ends of an open session that retrying cannot get past.
const FINAL_AFTER_OPEN = new Set([grpc.status.ABORTED, grpc.status.INVALID_ARGUMENT,
  grpc.status.FAILED_PRECONDITION, grpc.status.PERMISSION_DENIED, grpc.status.UNAUTHENTICATED]);

class Frame {
  constructor(batchId, table, keys, values, settle = null) {
    this.batchId = batchId;
    this.table = table;
    this.keys = keys;
    this.values = values;
    this.seq = 0;
    this.delivered = false;
    this.awaiting = false;
    this.abandoned = false;
    if (settle) {
      this.promise = settle.promise;
      this.resolve = settle.resolve;
      this.reject = settle.reject;
    } else {
      this.promise = new Promise((resolve, reject) => { this.resolve = resolve; this.reject = reject; });
      // An ignored promise must not end the process: its error also
      // rejects drain() and close().
      this.promise.catch(() => {});
    }
  }
}

/**
 * The learner's side of the Update stream. Numbers batches, keeps each
 * until the server reports it durable, and on a broken connection reopens
 * the session, reads the server's last applied seq and resends what is
 * above it: every batch is applied exactly once. A batch the server refuses
 * (unknown table, key out of range, a value that is not finite) consumes no
 * seq; it rejects its promise, and the batches after it are renumbered and
 * resent.
 *
 * Bounded: at most `maxRetained` batches, or `maxRetainedBytes` bytes (16
 * a pair, plus the table's name; a batch is taken while less is kept), wait
 * for durability; past that add() and addBatch() throw RESOURCE_EXHAUSTED
 * at once, and `await stream.room()` waits for space (at most timeoutMs). Errors reject the
 * batch's promise and also drain() and close(), so none goes unnoticed.
 */
class UpdateStream {
  constructor(client, producerId, options = {}) {
    if (typeof producerId !== 'string' || producerId === '') {
      throw new TypeError('an UpdateStream needs a producerId (a non-empty string)');
    }
    checkText(producerId, 'the producerId', 128);
    const {
      ackWhenDurable = false, maxBatch = 4096, maxDelayMs = 2, maxRetained = 256,
      maxRetainedBytes = 64 * 1024 * 1024, initialBackoffMs = 20, maxBackoffMs = 2000,
      timeoutMs = 30000, table = '',
    } = options;
    for (const [name, v] of [['maxRetained', maxRetained], ['maxRetainedBytes', maxRetainedBytes]]) {
      if (!Number.isSafeInteger(v) || v < 1) throw new RangeError(`${name} must be an integer of at least 1`);
    }
    this._stub = client._stub;
    this._client = client;
    this.producerId = producerId;
    this.table = table;
    this._ackWhenDurable = ackWhenDurable;
    this._maxBatch = maxBatch;
    this._maxDelayMs = maxDelayMs;
    this._maxRetained = maxRetained;
    this._maxRetainedBytes = maxRetainedBytes;
    this._backoff = [initialBackoffMs, maxBackoffMs];
    this._timeoutMs = timeoutMs;
    this._errors = []; // refused batches not yet thrown by drain or close
    this._gathering = new Map(); // table -> Frame that add() fills
    this._unsent = [];
    this._sent = [];
    this._nextId = 1;
    this._nextSeq = 1;
    this._durable = 0;
    this._closed = false;
    this._failure = null; // the server's final refusal
    this._call = null;
    this._opened = false;
    this._waiters = new Set();
    this._timer = null;
    this._reconnectTimer = null;
    this.reconnects = 0;
    this._lastError = null;
    this._maxSeq = null; // the highest seq this stream has numbered (null: never opened)
    this._onClose = () => {};
    this._connect(this._backoff[0]);
  }

  /** The highest seq the server has reported durable. */
  get durableSeq() { return this._durable; }

  /** Batches kept until durable (gathered pairs not counted). */
  get retained() { return this._unsent.length + this._sent.filter((f) => !f.abandoned).length; }

  /** Bytes kept until durable: 16 a pair, plus the table's name a batch, gathered pairs included. */
  get retainedBytes() {
    let bytes = 0;
    const count = (f) => { bytes += 16 * f.keys.length + f.table.length; };
    this._unsent.forEach(count);
    for (const f of this._sent) if (!f.abandoned) count(f);
    this._gathering.forEach(count);
    return bytes;
  }

  /** True when add() and addBatch() would throw RESOURCE_EXHAUSTED. */
  get full() { return this.retained >= this._maxRetained || this.retainedBytes >= this._maxRetainedBytes; }

  _checkOpen() {
    if (this._closed) throw this._failure || new CcbetaError(grpc.status.FAILED_PRECONDITION, 'the update stream is closed');
  }

  _checkRoom() {
    this._checkOpen();
    if (this.full) {
      throw new CcbetaError(grpc.status.RESOURCE_EXHAUSTED, `${this.retained} batches ` +
          `(${this.retainedBytes} bytes) await durability (maxRetained ${this._maxRetained}, ` +
          `maxRetainedBytes ${this._maxRetainedBytes}): await stream.room() before adding more`);
    }
  }

  // ", the last connection error: ..." when the connection has failed.
  lastError() {
    const e = this._lastError;
    return e ? `; the connection's last error: ${statusName(e.code)}: ${e.details || e.message}` : '';
  }

  /** Resolves when a batch can be added; rejects DEADLINE_EXCEEDED after timeoutMs. */
  room(timeoutMs = this._timeoutMs) {
    return this._wait(() => this._closed || !this.full, timeoutMs,
        () => `${this.retained} batches (${this.retainedBytes} bytes) have waited ${timeoutMs} ms for ` +
            `the server to make them durable (maxRetained ${this._maxRetained}, maxRetainedBytes ` +
            `${this._maxRetainedBytes})${this.lastError()}: is it up?`).then(() => this._checkOpen());
  }

  /** Queues one (key, return) pair; pairs for a table within maxDelayMs share a batch. */
  add(table, key, value) {
    checkText(table, 'the table name');
    const [k] = checkKeys([key]);
    const [v] = checkValues([value]);
    this._checkRoom();
    let frame = this._gathering.get(table);
    if (!frame) {
      frame = new Frame(this._nextId++, table, [], []);
      this._gathering.set(table, frame);
      this._armGatherTimer();
    }
    frame.keys.push(k);
    frame.values.push(v);
    if (frame.keys.length >= this._maxBatch) this._closeGathered(table);
    return frame.promise;
  }

  /** Queues one batch, applied in order; resolves to its BatchResult. */
  addBatch(table, keys, values) {
    checkText(table, 'the table name');
    const k = checkKeys(keys);
    const v = checkValues(values);
    if (k.length !== v.length) throw new RangeError(`${k.length} keys and ${v.length} values: one value per key`);
    this._checkRoom();
    if (this._gathering.has(table)) this._closeGathered(table);
    const frame = new Frame(this._nextId++, table, k, v);
    this._unsent.push(frame);
    this._pump();
    return frame.promise;
  }

  /** Sends what add() has gathered without waiting for maxDelayMs. */
  flush() {
    for (const table of [...this._gathering.keys()]) this._closeGathered(table);
  }

  /**
   * Resolves once every batch has its result (with durable: is durable).
   * Rejects with the first batch error since the last drain, the stream's
   * final refusal, or DEADLINE_EXCEEDED after timeoutMs.
   */
  async drain(options = {}) {
    const { durable = false, timeoutMs = this._timeoutMs } = options;
    this.flush();
    await this._wait(() => this._closed || (this._gathering.size === 0 && this._unsent.length === 0 &&
        this._sent.every((f) => f.abandoned || (f.delivered && !durable))), timeoutMs,
    () => `update stream not drained after ${timeoutMs} ms (${this.retained} batches outstanding` +
        `${this.lastError()})`);
    if (this._failure) throw this._failure;
    this._throwErrors();
  }

  /**
   * Stops the stream (what is not yet sent is dropped: drain first).
   * Batches without a result reject CANCELLED; a batch error not yet thrown
   * by drain throws here unless throwErrors is false.
   */
  async close(options = {}) {
    const { throwErrors = true } = options;
    if (!this._closed) {
      this._closed = true;
      clearTimeout(this._timer);
      clearTimeout(this._reconnectTimer);
      if (this._call) this._call.cancel();
      const cancelled = this._failure ||
          new CcbetaError(grpc.status.CANCELLED, "the stream closed before the batch's result");
      for (const f of [...this._sent, ...this._unsent, ...this._gathering.values()]) f.reject(cancelled);
      this._notify();
      this._onClose();
    }
    if (throwErrors) this._throwErrors();
  }

  _throwErrors() {
    if (this._errors.length === 0) return;
    const [first] = this._errors;
    const n = this._errors.length;
    this._errors = [];
    if (n === 1) throw first;
    throw new CcbetaError(first.code, `${first.details} (and ${n - 1} more batches refused)`);
  }

  // Resolves when `done()` holds (checked at every change), or rejects
  // DEADLINE_EXCEEDED with `message()` after timeoutMs.
  _wait(done, timeoutMs, message) {
    if (done()) return Promise.resolve();
    return new Promise((resolve, reject) => {
      const waiter = { done, resolve, timer: null };
      if (timeoutMs !== Infinity) {
        waiter.timer = setTimeout(() => {
          this._waiters.delete(waiter);
          reject(new CcbetaError(grpc.status.DEADLINE_EXCEEDED, message()));
        }, timeoutMs);
      }
      this._waiters.add(waiter);
    });
  }

  _notify() {
    for (const w of [...this._waiters]) {
      if (w.done()) {
        clearTimeout(w.timer);
        this._waiters.delete(w);
        w.resolve();
      }
    }
  }

  _closeGathered(table) {
    this._unsent.push(this._gathering.get(table));
    this._gathering.delete(table);
    this._pump();
  }

  _armGatherTimer() {
    if (this._timer) return;
    this._timer = setTimeout(() => {
      this._timer = null;
      this.flush();
    }, this._maxDelayMs);
  }

  // --- the connection's side ---

  _connect(backoffMs) {
    if (this._closed) return;
    const started = Date.now();
    const call = this._stub.Update();
    this._call = call;
    this._opened = false;
    call.on('data', (response) => {
      if (call !== this._call) return;
      if (!this._opened) this._onOpened(call, response);
      else this._handle(call, response);
    });
    call.on('error', (err) => this._onEnd(call, err, started, backoffMs));
    call.on('end', () => this._onEnd(call, null, started, backoffMs));
    call.write({ open: { producerId: this.producerId, ackWhenDurable: this._ackWhenDurable, table: this.table } });
  }

  _onEnd(call, err, started, backoffMs) {
    if (call !== this._call) return;
    this._call = null;
    call.cancel();
    // In a cluster, another node serves the table: the next connection goes
    // there (while it is not live, here again), where the session resumes
    // as after any reconnect: sessions name their table, so their seqs are
    // the table's, and the primary holds them.
    const moved = err && this._client.followMoved ? movedOf(err) : null;
    if (moved) {
      if (moved.primaryAddress) this._stub = this._client._stubFor(moved.primaryAddress);
    } else if (err && !this._opened && FINAL_OPEN.has(err.code)) {
      this._failure = new CcbetaError(err.code, `the server refused the update session: ${err.details}`);
      this.close({ throwErrors: false });
      return;
    } else if (err && this._opened && FINAL_AFTER_OPEN.has(err.code)) {
      // ABORTED: another session opened this producer id. Reconnecting
      // would take its batches' seqs for ours (their results "lost"),
      // and each session would take the producer from the other for ever.
      this._failure = new CcbetaError(err.code, err.code === grpc.status.ABORTED
        ? `another update session took over producer ${JSON.stringify(this.producerId)} (${err.details}): ` +
          'one session per producer id'
        : `the server ended the update session: ${err.details}`);
      this.close({ throwErrors: false });
      return;
    }
    if (err) this._lastError = err;
    if (err && this._opened && err.code === grpc.status.RESOURCE_EXHAUSTED) {
      // A message over the server's (or this client's) size limit ends the
      // stream. Sent again it would end every session: it is refused
      // instead, its seq unused.
      const frame = oversized(this._sent.filter((f) => f.awaiting && !f.abandoned), err.details);
      if (frame) {
        const error = new CcbetaError(err.code, `a batch of ${frame.keys.length} pairs is larger than ` +
            `a message may be (${err.details}): send it in parts`);
        this._errors.push(error);
        frame.reject(error);
        this._sent.splice(this._sent.indexOf(frame), 1);
      }
    }
    this._sent = this._sent.filter((f) => !f.abandoned);
    for (const f of this._sent) f.awaiting = false;
    this._opened = false;
    this._notify();
    if (this._closed) return;
    this.reconnects++;
    const next = Date.now() - started > 1000 ? this._backoff[0] : backoffMs;
    // The node stopped answering (not a refusal naming where the table
    // is): where is the table now? (A failover.)
    const relocate = err && !moved && this.table && this._client.followMoved &&
      this._client._known.length > 1 && RELOCATE_AFTER.has(err.code);
    this._reconnectTimer = setTimeout(() => {
      if (!relocate) {
        this._connect(Math.min(next * 2, this._backoff[1]));
        return;
      }
      this._client._relocate(this.table).then((stub) => {
        if (stub) this._stub = stub;
        if (!this._closed) this._connect(Math.min(next * 2, this._backoff[1]));
      });
    }, next);
  }

  _onOpened(call, response) {
    if (response.kind !== 'opened') {
      call.cancel(); // not the protocol: reconnect
      return;
    }
    const last = response.opened.lastAppliedSeq;
    this._lastError = null;
    if (this._maxSeq === null) {
      this._maxSeq = last; // the first open: what came before is the producer's past
    } else if (last > this._maxSeq) {
      // The server applied seqs this stream never sent: another session used
      // the producer id while this one was disconnected. Taking its batches
      // for ours would report as applied what never was.
      this._failure = new CcbetaError(grpc.status.ABORTED, `another session used producer ` +
          `${JSON.stringify(this.producerId)} while this stream was disconnected (the server has applied ` +
          `up to seq ${last}, this stream sent up to ${this._maxSeq}): one session per producer id`);
      this.close({ throwErrors: false });
      return;
    }
    this._durable = Math.max(this._durable, response.durableSeq);
    const lost = [];
    for (const f of this._sent) {
      f.awaiting = false;
      if (f.seq <= last && !f.delivered) {
        f.delivered = true;
        lost.push(f);
      }
    }
    let expected = last + 1;
    for (const f of this._sent) if (f.seq > last) f.seq = expected++;
    this._nextSeq = last + 1;
    this._opened = true;
    this._trim();
    for (const f of lost) f.resolve(batchResult(f, { resultLost: true }));
    this._pump();
    this._notify();
  }

  _pump() {
    if (!this._opened || this._closed) return;
    for (;;) {
      let frame = this._sent.find((f) => !f.awaiting && !f.abandoned && f.seq === this._nextSeq);
      if (!frame && this._unsent.length) {
        frame = this._unsent.shift();
        frame.seq = this._nextSeq;
        this._sent.push(frame);
        this._maxSeq = Math.max(this._maxSeq, frame.seq);
      }
      if (!frame) return;
      this._nextSeq++;
      frame.awaiting = true;
      this._call.write({ batch: { seq: frame.seq, table: frame.table, keys: frame.keys, values: frame.values } });
    }
  }

  _trim() {
    this._sent = this._sent.filter((f) => f.abandoned || f.awaiting || !f.delivered || f.seq > this._durable);
  }

  _handle(call, response) {
    if (response.kind === 'result') {
      const br = response.result;
      const frame = this._sent.find((f) => f.awaiting);
      if (!frame) {
        call.cancel(); // a reply nobody asked for: reconnect
        return;
      }
      if (frame.abandoned) {
        this._sent.splice(this._sent.indexOf(frame), 1);
      } else if (br.errorCode !== 0) {
        this._refused(frame, new CcbetaError(br.errorCode, br.errorMessage));
      } else {
        frame.awaiting = false;
        if (!frame.delivered) {
          frame.delivered = true;
          frame.resolve(batchResult(frame, {
            resultLost: br.duplicate, estimates: br.estimates, betas: br.betas, ccs: br.ccs, counts: br.counts,
          }));
        }
      }
    }
    this._durable = Math.max(this._durable, response.durableSeq);
    this._trim();
    this._pump();
    this._notify();
  }

  // The refused seq was not consumed: the batches sent after it will be
  // answered with gap errors; they are resent, renumbered.
  _refused(frame, error) {
    this._errors.push(error);
    frame.reject(error);
    const index = this._sent.indexOf(frame);
    this._sent.splice(index, 1);
    const again = [];
    for (const f of this._sent.slice(index)) {
      if (f.awaiting && !f.abandoned) {
        again.push(new Frame(f.batchId, f.table, f.keys, f.values, f));
        f.abandoned = true;
      }
    }
    this._unsent.unshift(...again);
    this._nextSeq = frame.seq;
  }
}

// The bytes of the UpdateRequest that carries `frame`, as gRPC serializes
// it (only asked after a size error, so the cost does not matter).
function encodedSize(frame) {
  return v1.Estimators.service.Update.requestSerialize(
      { batch: { seq: frame.seq, table: frame.table, keys: frame.keys, values: frame.values } }).length;
}

// Which unanswered batch a size error was about: the first larger than the
// limit gRPC names ("larger than max (N vs. LIMIT)"), else the largest.
// Not simply the oldest: a small batch sent before it may be unanswered yet.
function oversized(awaiting, details) {
  if (awaiting.length === 0) return null;
  const m = /\(\d+ vs\. (\d+)\)/.exec(details || '');
  if (m) {
    const over = awaiting.find((f) => encodedSize(f) > Number(m[1]));
    if (over) return over;
  }
  return awaiting.reduce((a, b) => (encodedSize(b) > encodedSize(a) ? b : a));
}

function batchResult(frame, fields) {
  return {
    batchId: frame.batchId, seq: frame.seq, table: frame.table, keys: frame.keys,
    resultLost: false, estimates: [], betas: [], ccs: [], counts: [], ...fields,
  };
}

module.exports = {
  Client, Table, UpdateStream, CcbetaError, rule, RULES, VERSION, status: grpc.status,
  // For the tests only.
  _internal: {
    encodedSize, oversized, serializeRequest: v1.Estimators.service.Update.requestSerialize,
    service: v1.Estimators.service,
  },
};

'use strict';
// The Node client against real ccbetad processes: calls, iterators, the
// exactly-once stream through SIGKILL restarts, errors and bounds.
const test = require('node:test');
const assert = require('node:assert/strict');
const fs = require('node:fs');
const path = require('node:path');
const ccbeta = require('..');
const { Daemon, tempDir } = require('./daemon');

const { Client, CcbetaError, rule, status } = ccbeta;

function rejectsWith(promise, code, pattern) {
  return assert.rejects(promise, (err) => {
    assert.ok(err instanceof CcbetaError, `not a CcbetaError: ${err}`);
    assert.equal(err.codeName, code, err.message);
    if (pattern) assert.match(err.details, pattern);
    return true;
  });
}

test('tables: create, get, list, reset, delete, with the server\'s errors', async (t) => {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });

  const info = await client.serverInfo();
  assert.match(info.version, /^\d+\.\d+\.\d+/);
  assert.ok(info.uptimeSeconds >= 0);

  const q = await client.createTable('q', [16, 4], { rule: rule('ccbeta', { k: 0.8 }), description: 'node' });
  assert.equal(q.entries, 64);
  assert.equal(q.rule.kind, 'ccbeta');
  assert.equal(q.rule.ccbeta.k, 0.8);
  assert.equal(q.rule.ccbeta.minBeta, 0.01); // the server fills in the defaults
  // The same configuration again is the same table; another names the field.
  assert.equal((await client.createTable('q', [16, 4], { rule: rule('ccbeta', { k: 0.8 }), description: 'node' })).name, 'q');
  await rejectsWith(client.createTable('q', [16, 4], { rule: rule('ccbeta', { k: 0.7 }), description: 'node' }),
      'ALREADY_EXISTS', /k/);
  await rejectsWith(client.createTable('Bad Name', [1]), 'INVALID_ARGUMENT');
  await rejectsWith(client.createTable('z', [0]), 'INVALID_ARGUMENT');
  await rejectsWith(client.createTable('f', [2], { rule: rule('fixed', { beta: 2 }) }), 'INVALID_ARGUMENT', /beta/);
  await client.createTable('f', [2], { rule: rule('fixed', { beta: 0.25 }), initialEstimate: 1.5 });

  assert.deepEqual((await client.listTables()).map((x) => x.name), ['f', 'q']);
  const [f] = await client.lookup('f', [1]);
  assert.equal(f.estimate, 1.5);
  assert.equal(f.count, 0);
  await rejectsWith(client.getTable('nope'), 'NOT_FOUND');
  await rejectsWith(client.lookup('q', [64]), 'OUT_OF_RANGE');
  await client.deleteTable('f');
  await rejectsWith(client.deleteTable('f'), 'NOT_FOUND');
  assert.equal((await client.resetTable('q')).totalUpdates, 0);
});

test('rules and keys are checked at the call, with messages that say what is wrong', () => {
  assert.throws(() => rule('ccbeat'), /unknown rule "ccbeat"; the rules are ccbeta, fixed/);
  assert.throws(() => rule('fixed'), /fixed needs beta/);
  assert.throws(() => rule('idbd', { k: 1 }), /idbd has no parameter "k"; it has theta, initialBeta/);
  assert.throws(() => rule('ccbeta', { k: '0.9' }), /a number/);
  assert.throws(() => rule('ccbeta', { normalisation: 'rawish' }), /one of sign, raw/);
  assert.deepEqual(rule('ccbeta', { min_beta: 0.1, normalisation: 'raw' }),
      { ccbeta: { minBeta: 0.1, normalisation: 'NORMALISATION_RAW' } });
  assert.deepEqual(rule('delta_bar_delta', { kappa: 0.1 }), { deltaBarDelta: { kappa: 0.1 } });
  assert.equal(ccbeta.RULES.length, 15);

  const client = new Client('unix:/nonexistent');
  const stream = client.updateStream('p');
  try {
    assert.throws(() => stream.add('q', 1.5, 1), /key at index 0 is 1.5 \(number\): keys are integers/);
    assert.throws(() => stream.add('q', -1, 1), /keys are from 0 to 2\*\*64 - 1/);
    assert.throws(() => stream.add('q', 2 ** 60, 1), /pass a BigInt/);
    assert.throws(() => stream.add('q', '3', 1), TypeError);
    assert.throws(() => stream.add('q', 3, '1'), /value at index 0 is 1 \(string\)/);
    assert.throws(() => stream.addBatch('q', [1, 2], [1]), /2 keys and 1 values/);
    assert.throws(() => stream.addBatch('q', 'ab', [1, 2]), /array/);
    assert.throws(() => client.updateStream(''), /needs a producerId/);
    assert.equal(stream.retained, 0); // nothing refused was queued
  } finally {
    stream.close();
    client.close();
  }
});

test('a refused batch rejects its promise, drain and close; the batches after it apply', async (t) => {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [4]);

  const stream = client.updateStream('refusals');
  const good1 = stream.addBatch('q', [0], [1]);
  const missing = stream.addBatch('nope', [0], [1]);
  const infinite = stream.addBatch('q', [1], [Infinity]);
  const outside = stream.addBatch('q', [4], [1]);
  const good2 = stream.addBatch('q', [0, 0], [3, 5]);
  await rejectsWith(missing, 'NOT_FOUND');
  await rejectsWith(infinite, 'INVALID_ARGUMENT');
  await rejectsWith(outside, 'OUT_OF_RANGE');
  assert.deepEqual((await good1).estimates, [1]);
  const r2 = await good2;
  assert.equal(r2.seq, 2); // the refused batches consumed no seq
  assert.deepEqual(r2.counts, [2, 3]);
  await rejectsWith(stream.drain(), 'NOT_FOUND', /and 2 more batches refused/);
  await stream.drain({ durable: true }); // thrown once, then clear
  assert.equal(stream.durableSeq, 2);

  const bad = stream.addBatch('nope', [0], [1]); // ignored promise: no unhandled rejection
  await assert.rejects(bad);
  await assert.rejects(stream.close(), /NOT_FOUND/);
  assert.throws(() => stream.add('q', 0, 1), /the update stream is closed/);
  assert.equal((await client.getTable('q')).totalUpdates, 3);
});

test('a batch larger than the server takes is refused; the stream goes on', async (t) => {
  const daemon = await new Daemon(tempDir(), ['--max_message_bytes=65536']).start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [8192]);
  const stream = client.updateStream('big');
  const before = stream.addBatch('q', [0], [1]);
  const keys = [...Array(8192).keys()];
  const big = stream.addBatch('q', keys, keys.map(() => 1)); // 128 KiB
  const after = stream.addBatch('q', [1], [2]);
  await rejectsWith(big, 'RESOURCE_EXHAUSTED', /a batch of 8192 pairs is larger than a message may be.*send it in parts/);
  assert.equal((await before).seq, 1);
  assert.equal((await after).seq, 2);
  await rejectsWith(stream.drain({ durable: true }), 'RESOURCE_EXHAUSTED');
  await stream.close();
  assert.equal((await client.getTable('q')).totalUpdates, 2);
});

test('a size error blames the batch over the limit, not an older small one still unanswered', () => {
  const { encodedSize, oversized, serializeRequest } = ccbeta._internal;
  const frame = (seq, table, keys) => ({ seq, table, keys, values: keys.map((k) => k / 3) });
  const frames = [frame(1, 'q', [0]), frame(2, 'q', [...Array(5000).keys()]), frame(3, 'q', [1, 2])];
  for (const f of [...frames, frame(2 ** 40, 'x'.repeat(63), [2 ** 50, 0, 127, 128]), frame(7, 'q', [])]) {
    const bytes = serializeRequest({ batch: { seq: f.seq, table: f.table, keys: f.keys, values: f.values } });
    assert.equal(encodedSize(f), bytes.length);
  }
  const big = encodedSize(frames[1]);
  assert.equal(oversized(frames, `Received message larger than max (${big} vs. 65536)`), frames[1]);
  assert.equal(oversized(frames, 'no sizes named'), frames[1]); // the largest
  assert.equal(oversized([], 'x'), null);
});

test('a second session on one producer id ends the first, whose batches reject: none counts twice or vanishes', async (t) => {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [2]);
  const first = client.updateStream('shared');
  assert.equal((await first.addBatch('q', [1], [1])).seq, 1);
  const second = client.updateStream('shared');
  assert.equal((await second.addBatch('q', [1], [1])).seq, 2);
  // The first learns of it when the server ends its session (ABORTED); a
  // batch sent meanwhile rejects, applied by nobody.
  let sent;
  try {
    sent = first.addBatch('q', [1], [1]);
  } catch (err) {
    sent = Promise.reject(err); // it knew already
  }
  await rejectsWith(sent, 'ABORTED', /another update session took over producer "shared".*one session per producer id/);
  await rejectsWith(first.drain(), 'ABORTED');
  assert.throws(() => first.addBatch('q', [1], [1]), /took over/);
  assert.equal(first.reconnects, 0); // not retried: it would take the other's seqs
  assert.equal((await second.addBatch('q', [1], [1])).seq, 3);
  assert.equal((await client.lookup('q', [1]))[0].count, 3);
});

test('a stream that was away while another session used its producer id fails instead of claiming those batches', async (t) => {
  const dir = tempDir();
  let daemon = await new Daemon(dir).start();
  const client = new Client(daemon.target, { timeoutMs: 60000 });
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [2]);
  const away = client.updateStream('shared-later', { maxBackoffMs: 50 });
  assert.equal((await away.addBatch('q', [0], [1])).seq, 1);
  await away.drain({ durable: true });
  await daemon.stop();
  // Meanwhile, the same database served on another socket, where another
  // session of the producer applies two batches.
  const other = new Daemon(tempDir());
  other.args[1] = `--db=${path.join(dir, 'ccbeta.db')}`;
  await other.start();
  const elsewhere = new Client(other.target);
  const s2 = elsewhere.updateStream('shared-later');
  assert.deepEqual([(await s2.addBatch('q', [0], [1])).seq, (await s2.addBatch('q', [0], [1])).seq], [2, 3]);
  await s2.drain({ durable: true });
  await elsewhere.close();
  await other.stop();
  const pending = away.addBatch('q', [0], [1]); // sent when its server is back
  daemon = await new Daemon(dir).start();
  await rejectsWith(pending, 'ABORTED', /another session used producer "shared-later" while this stream was disconnected \(the server has applied up to seq 3, this stream sent up to 1\)/);
  assert.equal((await client.lookup('q', [0]))[0].count, 3); // nothing claimed, nothing lost
});

test('inputs that would end a stream are refused at the call', async (t) => {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target, { timeoutMs: 500 });
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [2]);
  const stream = client.updateStream('inputs');
  assert.throws(() => stream.addBatch('\uD800', [0], [1]), /lone surrogate/);
  assert.throws(() => stream.add(5, 0, 1), /the table name is 5 \(number\): a string/);
  assert.throws(() => client.updateStream('p'.repeat(129)), /129 bytes of UTF-8: at most 128/);
  assert.throws(() => client.updateStream('\uDFFF'), /lone surrogate/);
  assert.equal((await stream.addBatch('q', [0], [1])).seq, 1); // the stream is untouched
  await stream.close();
  await assert.rejects(client.createTable('big', [2 ** 32 + 3]), /dimension 0 is 4294967299: a whole number from 0 to 4294967295/);
  await assert.rejects(client.createTable('r', [2], { rule: { bogus: {} } }), /make it with rule\(name, params\)/);
  await assert.rejects(client.createTable('r', [2], { rule: { reducing: {}, fixed: { beta: 1 } } }), /make it with rule/);
  await assert.rejects(client.createTable('r', [2], { initialEstimate: 'x' }), /initialEstimate is x/);
  assert.deepEqual((await client.listTables()).map((x) => x.name), ['q']); // nothing was made
  await assert.rejects(async () => { for await (const e of client.scan('q', { limit: -1 })) void e; }, /limit is -1/);
  await assert.rejects(async () => { for await (const u of client.watch('q', { minIntervalMs: -5 })) void u; }, /minIntervalMs is -5/);
  const q = client.table('q', { producerId: 'late' });
  await daemon.kill();
  const started = Date.now();
  await rejectsWith(q.apply([0], [1]), 'DEADLINE_EXCEEDED', /no result after 500 ms; the connection's last error: UNAVAILABLE.*applied once when the server is back/);
  assert.ok(Date.now() - started < 5000);
  await client.close();
  await rejectsWith(client.listTables(), 'CANCELLED', /the client is closed/);
  assert.throws(() => client.updateStream('after'), /the client is closed/);
  await rejectsWith(q.apply([0], [1]), 'CANCELLED', /the client is closed/);
  await rejectsWith(client.table('q', { producerId: 'new' }).apply([0], [1]), 'CANCELLED');
  await assert.rejects(client.createTable('r', [2], { rule: { ccbeta: { bogus: 1 } } }), /ccbeta has no parameter "bogus"/);
  await assert.rejects(client.createTable('r', [2], null), /the client is closed/); // null options are none
  await assert.rejects(client.getTable('\uD800'), /lone surrogate/);
});

test('closing the client ends its watches and lets the process exit', async (t) => {
  const daemon = await new Daemon().start();
  t.after(() => daemon.stop());
  const { execFile } = require('node:child_process');
  const script = `
    const ccbeta = require(${JSON.stringify(path.join(__dirname, '..'))});
    (async () => {
      const client = new ccbeta.Client(${JSON.stringify(daemon.target)});
      await client.createTable('w', [2]);
      const updates = client.watch('w');
      await updates.next();
      const pending = updates.next();
      await client.close();
      console.log('after close:', JSON.stringify(await pending));
    })();`;
  const out = await new Promise((resolve, reject) => {
    execFile(process.execPath, ['-e', script], { timeout: 10000 },
        (err, stdout, stderr) => (err ? reject(new Error(`${err.message} ${stderr}`)) : resolve(stdout)));
  });
  assert.equal(out.trim(), 'after close: {"done":true}');
});

test('exactly once through SIGKILL restarts: every pair applied once', async (t) => {
  const dir = tempDir();
  let daemon = await new Daemon(dir).start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [100], { rule: rule('reducing') });

  const stream = client.updateStream('robot-1', { timeoutMs: 60000 });
  const sent = new Array(100).fill(0);
  const results = [];
  const batches = 600;
  for (let b = 0; b < batches; b++) {
    if (stream.full) await stream.room();
    const keys = [b % 100, (b * 7) % 100, (b * 13) % 100];
    for (const k of keys) sent[k]++;
    results.push(stream.addBatch('q', keys, [b, b, b]));
    if (b === 200 || b === 400) {
      await daemon.kill(); // whatever was in flight is resent, applied once
      daemon = await new Daemon(dir).start();
    }
  }
  await stream.drain({ durable: true, timeoutMs: 60000 });
  const done = await Promise.all(results);
  assert.deepEqual(done.map((r) => r.seq), Array.from({ length: batches }, (_, i) => i + 1));
  assert.ok(stream.reconnects >= 2, `reconnects ${stream.reconnects}`);
  const entries = await client.lookup('q', [...Array(100).keys()]);
  assert.deepEqual(entries.map((e) => e.count), sent);
  assert.equal((await client.getTable('q')).totalUpdates, 3 * batches);
  await stream.close();

  // A new process with the same producer resumes after the last seq.
  const again = client.updateStream('robot-1');
  assert.equal((await again.addBatch('q', [0], [1])).seq, batches + 1);
  await again.close();
});

// A client whose server had a table q of 4 entries, and was then killed.
async function clientOfADeadServer(t) {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); });
  await client.createTable('q', [4]);
  await daemon.kill();
  return client;
}

test('bounded: a dead server fills the stream, add fails fast, room and drain time out', async (t) => {
  const client = await clientOfADeadServer(t);

  const stream = client.updateStream('dead', { maxRetained: 8, timeoutMs: 300 });
  const pending = [];
  for (let i = 0; i < 8; i++) pending.push(stream.addBatch('q', [0], [i]));
  assert.ok(stream.full);
  assert.throws(() => stream.addBatch('q', [0], [9]), (err) => err.codeName === 'RESOURCE_EXHAUSTED');
  assert.throws(() => stream.add('q', 0, 9), /8 batches \(136 bytes\) await durability \(maxRetained 8,/);
  const started = Date.now();
  await rejectsWith(stream.room(), 'DEADLINE_EXCEEDED', /is it up\?/);
  await rejectsWith(stream.drain({ timeoutMs: 200 }), 'DEADLINE_EXCEEDED', /8 batches outstanding/);
  assert.ok(Date.now() - started < 5000);
  await stream.close();
  for (const p of pending) await rejectsWith(p, 'CANCELLED');
  await rejectsWith(client.listTables(), 'UNAVAILABLE');
});

test('bounded in bytes: a dead server, maxRetainedBytes', async (t) => {
  const client = await clientOfADeadServer(t);

  const stream = client.updateStream('dead-bytes', { maxRetainedBytes: 100, timeoutMs: 300 });
  const first = stream.addBatch('q', [0, 1, 2, 3, 0, 1], [1, 1, 1, 1, 1, 1]); // 97 bytes
  assert.equal(stream.retainedBytes, 6 * 16 + 1);
  assert.ok(!stream.full);
  const second = stream.addBatch('q', [2], [1]); // taken: under the bound before it
  assert.equal(stream.retainedBytes, 97 + 17);
  assert.ok(stream.full);
  assert.equal(stream.retained, 2);
  assert.throws(() => stream.add('q', 3, 1), (err) => err.codeName === 'RESOURCE_EXHAUSTED' &&
      /2 batches \(114 bytes\) await durability \(maxRetained 256, maxRetainedBytes 100\)/.test(err.message));
  await rejectsWith(stream.room(), 'DEADLINE_EXCEEDED', /maxRetainedBytes 100\).*is it up\?/);
  await stream.close();
  for (const p of [first, second]) await rejectsWith(p, 'CANCELLED');
  assert.throws(() => client.updateStream('bad', { maxRetainedBytes: 0 }), RangeError);
  assert.throws(() => client.updateStream('bad', { maxRetained: 1.5 }), RangeError);
});

test('table handles: lockstep apply, also across a restart, and sync', async (t) => {
  const dir = tempDir();
  let daemon = await new Daemon(dir).start();
  const client = new Client(daemon.target, { timeoutMs: 60000 });
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [8], { rule: rule('fixed', { beta: 0.5 }) });
  const q = client.table('q', { producerId: 'learner' });

  const r = await q.apply([3, 3], [4, 8]);
  assert.deepEqual(r.estimates, [2, 5]);
  assert.deepEqual(r.betas, [0.5, 0.5]);
  assert.deepEqual(r.counts, [1, 2]);
  await q.sync();
  await daemon.kill();
  daemon = await new Daemon(dir).start();
  const r2 = await q.apply([3], [1]); // the stream reconnects by itself
  assert.equal(r2.estimates[0], 3);
  assert.equal(r2.seq, 2);
  assert.deepEqual((await q.lookup([3])).map((e) => e.count), [3]);
  await assert.rejects(client.table('q').apply([0], [1]), /needs a producerId/);
  await rejectsWith(client.table('nope', { producerId: 'x' }).apply([0], [1]), 'NOT_FOUND');
  await q.close();
});

test('scan pages and restore: a table copied entry for entry, rule state included', async (t) => {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  const n = 10000; // three pages of 4096
  await client.createTable('a', [n]);
  await client.createTable('b', [n]);
  const stream = client.updateStream('scan');
  const keys = [...Array(n).keys()];
  await stream.addBatch('a', keys, keys.map((k) => Math.sin(k)));
  await stream.addBatch('a', keys, keys.map((k) => Math.cos(k)));
  await stream.close();

  const entries = [];
  for await (const e of client.scan('a')) entries.push(e);
  assert.equal(entries.length, n);
  assert.deepEqual(entries.map((e) => e.key), keys);
  assert.equal(entries[7].ruleState.length, 3);
  assert.equal(await client.restore('b', entries), n);
  const copy = [];
  for await (const e of client.table('b').scan()) copy.push(e);
  assert.deepEqual(copy, entries);

  const some = [];
  for await (const e of client.scan('a', { startKey: 9998 })) some.push(e.key);
  assert.deepEqual(some, [9998, 9999]);
  let seen = 0;
  for await (const e of client.scan('a')) { if (++seen === 5) break; } // cancels the stream
  assert.equal(seen, 5);
  await assert.rejects(async () => { for await (const e of client.scan('nope')) void e; }, /NOT_FOUND/);
  await assert.rejects(async () => { for await (const e of client.scan('a', { startKey: n })) void e; }, /OUT_OF_RANGE/);
  await rejectsWith(client.restore('b', [{ key: 0, estimate: NaN, ruleState: [0, 0, 0] }]), 'INVALID_ARGUMENT');
});

test('watch yields the first state, then each change once', async (t) => {
  const daemon = await new Daemon().start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('w', [5000]); // a first state in two parts
  const updates = client.watch('w', { minIntervalMs: 10 });
  const first = await updates.next();
  assert.equal(first.value.length, 5000);
  const q = client.table('w', { producerId: 'watcher' });
  await q.apply([42, 7], [1, 2]);
  const changed = (await updates.next()).value;
  assert.deepEqual(changed.map((e) => [e.key, e.estimate]), [[7, 2], [42, 1]]);
  await q.close();

  const deleted = client.watch('w', { keys: [1] });
  assert.equal((await deleted.next()).value.length, 1);
  await client.deleteTable('w');
  await rejectsWith(deleted.next(), 'NOT_FOUND');
  await updates.return(); // a watch ends when the loop leaves it
});

test('backup writes a database another ccbetad serves', async (t) => {
  const dir = tempDir();
  const backups = path.join(dir, 'backups');
  fs.mkdirSync(backups);
  const daemon = await new Daemon(dir, [`--backup_dir=${backups}`]).start();
  const client = new Client(daemon.target);
  t.after(async () => { await client.close(); await daemon.stop(); });
  await client.createTable('q', [4]);
  const q = client.table('q', { producerId: 'b' });
  await q.apply([1], [7]);
  await q.sync(); // a backup copies what is committed
  await q.close();
  assert.ok(await client.backup('copy.db') > 0);
  await rejectsWith(client.backup('copy.db'), 'ALREADY_EXISTS');
  await rejectsWith(client.backup('../out.db'), 'INVALID_ARGUMENT');

  const other = new Daemon(tempDir());
  other.args[1] = `--db=${path.join(backups, 'copy.db')}`;
  await other.start();
  const reader = new Client(other.target);
  assert.equal((await reader.lookup('q', [1]))[0].estimate, 7);
  await reader.close();
  await other.stop();
});

test('tokens: sent on every call; a wrong one is refused, the stream stops', async (t) => {
  const dir = tempDir();
  const tokens = path.join(dir, 'tokens');
  fs.writeFileSync(tokens, 'reader-token-0123456789 read\nwriter-token-0123456789 write\n', { mode: 0o600 });
  const daemon = await new Daemon(dir, [`--tokens=${tokens}`]).start({ token: 'reader-token-0123456789' });
  const writer = new Client(daemon.target, { token: 'writer-token-0123456789' });
  const reader = new Client(daemon.target, { token: 'reader-token-0123456789' });
  const nobody = new Client(daemon.target);
  t.after(async () => { await writer.close(); await reader.close(); await nobody.close(); await daemon.stop(); });

  await rejectsWith(nobody.listTables(), 'UNAUTHENTICATED');
  await rejectsWith(reader.createTable('q', [2]), 'PERMISSION_DENIED');
  await writer.createTable('q', [2]);
  assert.deepEqual((await reader.listTables()).map((x) => x.name), ['q']);
  const stream = reader.updateStream('r');
  const refused = stream.addBatch('q', [0], [1]);
  await rejectsWith(refused, 'PERMISSION_DENIED', /refused the update session/);
  await rejectsWith(stream.drain(), 'PERMISSION_DENIED');
  assert.equal(stream.reconnects, 0); // a final refusal is not retried
});

test('the example: tabular Q-learning on a chain, through the service', async (t) => {
  const daemon = await new Daemon().start();
  t.after(() => daemon.stop());
  const { execFile } = require('node:child_process');
  const example = path.join(__dirname, '..', 'examples', 'qlearning.js');
  const out = await new Promise((resolve, reject) => {
    execFile(process.execPath, [example, '--target', daemon.target, '--episodes', '300'],
        { timeout: 120000 }, (err, stdout, stderr) => (err ? reject(new Error(stderr || err.message)) : resolve(stdout)));
  });
  const m = out.match(/greedy policy: (\S+), (\d+) steps to the goal/);
  assert.ok(m, out);
  assert.equal(m[1], '>>>>>>>>>'); // right in every state
  assert.equal(Number(m[2]), 9);
});

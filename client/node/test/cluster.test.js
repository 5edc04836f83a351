'use strict';
// The Node client against a cluster: a real etcd member (Debian's
// etcd-server, on unix sockets) and two real ccbetad nodes. Calls made
// through the node that does not serve a table follow it to its primary;
// with followMoved off, the refusal names it.
const test = require('node:test');
const assert = require('node:assert');
const fs = require('node:fs');
const path = require('node:path');
const { spawn } = require('node:child_process');
const ccbeta = require('..');
const { Daemon, tempDir } = require('./daemon');

const ETCD = '/usr/bin/etcd';

async function waitUntil(what, predicate, ms = 30000) {
  const until = Date.now() + ms;
  while (Date.now() < until) {
    if (await predicate()) return;
    await new Promise((r) => setTimeout(r, 50));
  }
  throw new Error(`${what} did not happen within ${ms} ms`);
}

// A real etcd member and nodes a and b (--node_lease=2s); `body(nodes)`,
// then every node still running stops cleanly.
async function withCluster(body) {
  assert.ok(fs.existsSync(ETCD), `${ETCD} is missing: deploy/install-deps.sh installs etcd-server`);
  const dir = tempDir();
  // etcd's unix://NAME listens on NAME in its working folder.
  const etcd = spawn(ETCD, ['--name', 'm0', '--data-dir', 'm0.etcd',
    '--listen-client-urls', 'unix://client:0', '--advertise-client-urls', 'unix://client:0',
    '--listen-peer-urls', 'unix://peer:0', '--initial-advertise-peer-urls', 'unix://peer:0',
    '--initial-cluster', 'm0=unix://peer:0'], { cwd: dir, stdio: ['ignore', 'ignore', 'pipe'] });
  let etcdLog = '';
  etcd.stderr.on('data', (d) => { etcdLog += d; });
  const nodes = {};
  const killed = new Set();
  try {
    // Its socket is there before it has elected itself; this line is not.
    await waitUntil('etcd serving', () => etcdLog.includes('ready to serve client requests'));
    for (const name of ['a', 'b']) {
      const nodeDir = path.join(dir, name);
      fs.mkdirSync(nodeDir);
      const d = new Daemon(nodeDir, [`--etcd=unix:${path.join(dir, 'client:0')}`,
        `--node_id=node-${name}`, `--advertise=unix:${path.join(nodeDir, 'sock')}`,
        '--node_lease=2s']);
      nodes[name] = await d.start();
    }
    const probe = new ccbeta.Client(nodes.a.target);
    await waitUntil('both nodes registered', async () => (await probe.locate()).nodes.length === 2);
    await probe.close();
    await body(nodes, killed);
  } finally {
    for (const [name, d] of Object.entries(nodes)) {
      if (killed.has(name)) continue;
      const { code } = await d.stop();
      assert.strictEqual(code, 0, d.log);
    }
    etcd.kill('SIGTERM');
    await new Promise((r) => etcd.on('exit', r));
  }
}

// Every entry a scan yields.
async function collect(entries) {
  const out = [];
  for await (const e of entries) out.push(e);
  return out;
}

test('calls follow a table to its primary', () => withCluster(async (nodes) => {
  const a = new ccbeta.Client(nodes.a.target);
  for (let i = 0; i < 8; ++i) await a.createTable(`t${i}`, [4, 2]);
  const located = await a.locate();
  assert.deepStrictEqual(located.locations.map((l) => l.table), [0, 1, 2, 3, 4, 5, 6, 7].map((i) => `t${i}`));
  const onB = located.locations.filter((l) => l.primaryNode === 'node-b').map((l) => l.table);
  assert.ok(onB.length > 0, 'rendezvous hashing put none of eight tables on node-b');
  const table = onB[0];
  // Made through node a, served by node b.
  assert.strictEqual((await a.getTable(table)).name, table);
  assert.strictEqual((await a.lookup(table, [0, 1, 2])).length, 3);
  assert.deepStrictEqual((await collect(a.scan(table))).map((e) => e.key), [0, 1, 2, 3, 4, 5, 6, 7]);
  assert.ok(!(await a.listTables()).some((t) => t.name === table));
  assert.strictEqual((await a.locate([table])).locations[0].primaryAddress, nodes.b.target);
  await assert.rejects(a.locate(['nope']), (e) => e.codeName === 'NOT_FOUND');

  // An update stream and a lockstep handle opened through node a go to node b.
  const stream = a.updateStream(`robot/${table}`, { table, maxBatch: 4 });
  const results = [];
  for (let i = 0; i < 40; ++i) results.push(stream.add(table, i % 8, 0.5 * i));
  await stream.drain({ durable: true });
  const seqs = (await Promise.all(results)).filter((_, i) => i % 4 === 0).map((r) => r.seq);
  assert.deepStrictEqual(seqs, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
  assert.ok(stream.reconnects >= 1);
  await stream.close();
  const q = a.table(table, { producerId: 'robot/lockstep' });
  for (let i = 1; i <= 5; ++i) assert.strictEqual((await q.apply([1], [1.0])).seq, i);
  await q.sync();
  await q.close();
  assert.strictEqual((await a.getTable(table)).totalUpdates, 45);
  assert.strictEqual(await a.sync(`robot/${table}`, table), 10);

  a.followMoved = false;
  await assert.rejects(a.getTable(table), (e) => {
    assert.strictEqual(e.codeName, 'FAILED_PRECONDITION');
    assert.strictEqual(e.moved.primaryNode, 'node-b');
    assert.strictEqual(e.moved.primaryAddress, nodes.b.target);
    return true;
  });
  await assert.rejects(collect(a.scan(table)), (e) => e.codeName === 'FAILED_PRECONDITION' &&
    e.moved.primaryNode === 'node-b');
  await a.close();
}));

test('a stream with seeds resumes exactly once where its table failed over', () => withCluster(async (nodes, killed) => {
  const a = new ccbeta.Client(nodes.a.target);
  for (let i = 0; i < 8; ++i) await a.createTable(`f${i}`, [8]);
  const onA = (await a.locate()).locations.filter((l) => l.primaryNode === 'node-a').map((l) => l.table);
  assert.ok(onA.length > 0, 'rendezvous hashing put none of eight tables on node-a');
  const table = onA[0];
  await waitUntil('node-b in sync', async () =>
    (await a.locate([table])).locations[0].inSyncNodes.join() === 'node-b');
  await a.close();
  const learner = new ccbeta.Client(nodes.a.target, {
    seeds: [nodes.b.target], keepaliveMs: 1000, keepaliveTimeoutMs: 1000,
  });
  const stream = learner.updateStream(`robot/${table}`, { table, maxBatch: 16 });
  const sent = new Array(8).fill(0);
  const results = [];
  const add = (n) => {
    for (let i = 0; i < n; ++i) {
      results.push(stream.add(table, i % 8, 1.0));
      sent[i % 8] += 1;
    }
  };
  add(2000);
  await stream.drain({ durable: true });
  add(1000); // in flight when the primary dies
  await nodes.a.kill();
  killed.add('a');
  add(2000);
  await stream.drain({ durable: true, timeoutMs: 60000 });
  await Promise.all(results);
  await stream.close();
  await learner.close();
  const b = new ccbeta.Client(nodes.b.target);
  const location = (await b.locate([table])).locations[0];
  assert.strictEqual(location.primaryNode, 'node-b');
  assert.strictEqual(Number(location.epoch), 2);
  const counts = (await b.lookup(table, [0, 1, 2, 3, 4, 5, 6, 7])).map((e) => Number(e.count));
  assert.deepStrictEqual(counts, sent, 'each update applied exactly once');
  await b.close();
}));

test('with its node dead, unary calls ask the seeds', () => withCluster(async (nodes, killed) => {
  const a = new ccbeta.Client(nodes.a.target);
  for (let i = 0; i < 8; ++i) await a.createTable(`s${i}`, [4]);
  const onB = (await a.locate()).locations.filter((l) => l.primaryNode === 'node-b').map((l) => l.table);
  assert.ok(onB.length > 0, 'rendezvous hashing put none of eight tables on node-b');
  await a.close();
  const table = onB[0];
  await nodes.a.kill();
  killed.add('a');
  const client = new ccbeta.Client(nodes.a.target, { seeds: [nodes.b.target], timeoutMs: 5000 });
  assert.strictEqual((await client.getTable(table)).name, table);
  assert.strictEqual((await client.lookup(table, [0, 1])).length, 2);
  assert.strictEqual((await collect(client.scan(table))).length, 4);
  await client.resetTable(table);
  // (A call about one node stays there.)
  await assert.rejects(client.serverInfo(), (e) => e.code === ccbeta.status.UNAVAILABLE);
  await waitUntil('node-a gone', async () => (await client.locate()).nodes.length === 1);
  assert.strictEqual(await client.drainNode('node-b'), false);
  assert.strictEqual((await client.locate()).nodes[0].draining, true);
  assert.strictEqual(await client.drainNode('node-b', true), true);
  assert.strictEqual((await client.locate()).nodes[0].draining, false);
  assert.strictEqual(await client.drainNode('node-b', true), false, 'not drained: nothing to undo');
  await assert.rejects(client.drainNode('no such id!'), (e) => e.code === ccbeta.status.INVALID_ARGUMENT);
  await assert.rejects(client.moveTable(table, 'node-z'), (e) => e.code === ccbeta.status.FAILED_PRECONDITION);
  await client.close();
  const alone = new ccbeta.Client(nodes.a.target, { timeoutMs: 2000 });
  await assert.rejects(alone.getTable(table), (e) => e.code === ccbeta.status.UNAVAILABLE);
  await alone.close();
}));

// While a move waits for its new node (stopped here, so that it gives up),
// the table is served nowhere (UNAVAILABLE with the moved trailer and no
// address): getTable and scan wait and ask again.
test('a unary call during a move waits until the table is served again', () => withCluster(async (nodes) => {
  const a = new ccbeta.Client(nodes.a.target);
  for (let i = 0; i < 8; ++i) await a.createTable(`m${i}`, [4]);
  const table = (await a.locate()).locations.find((l) => l.primaryNode === 'node-a').table;
  await waitUntil('node-b in sync', async () =>
    (await a.locate([table])).locations[0].inSyncNodes.join() === 'node-b');
  nodes.b.process.kill('SIGSTOP');
  const reader = new ccbeta.Client(nodes.a.target, { timeoutMs: 10000 });
  let moving = null;
  try {
    const handle = a.table(table, { producerId: 'mover-test' });
    await handle.apply([0], [1.0]); // applied at node-a; node-b acknowledges none of it
    moving = a.moveTable(table, 'node-b').then(() => null, (e) => e);
    await new Promise((r) => setTimeout(r, 300)); // fenced by now, waiting for node-b
    const asked = Date.now();
    const [got, scanned] = await Promise.all([reader.getTable(table),
      collect(reader.scan(table)).then((entries) => ({ entries, waited: Date.now() - asked }))]);
    const waited = Date.now() - asked;
    assert.ok(await moving, 'node-b, stopped, cannot take the table');
    assert.strictEqual(got.name, table);
    assert.ok(waited > 500, `answered after ${waited} ms, while the table was fenced?`);
    assert.strictEqual(scanned.entries.length, 4);
    assert.ok(scanned.waited > 500, `scanned after ${scanned.waited} ms, while the table was fenced?`);
  } finally {
    nodes.b.process.kill('SIGCONT');
    if (moving) await moving;
    await reader.close();
    await a.close();
  }
}));

// A node that answers every Locate with 10,000 nodes (one of a 5,000-byte
// address) and no primary, in this process: a hostile or broken cluster
// member. The client keeps 64 at most, none that long.
test('a node that names thousands of nodes is not believed without bound', async () => {
  const grpc = require('@grpc/grpc-js');
  let locates = 0;
  const server = new grpc.Server();
  server.addService(ccbeta._internal.service, {
    Locate: (call, done) => {
      locates += 1;
      const nodes = [{ address: `unix:/nonexistent/${'a'.repeat(5000)}` }];
      for (let i = 0; i < 10000; i += 1) nodes.push({ address: `unix:/nonexistent/n${i}` });
      done(null, { nodes, locations: call.request.tables.map((table) => ({ table })) });
    },
  });
  const dir = tempDir();
  const target = `unix:${path.join(dir, 'flood.sock')}`;
  await new Promise((resolve, reject) => server.bindAsync(target, grpc.ServerCredentials.createInsecure(),
    (err) => (err ? reject(err) : resolve())));
  const client = new ccbeta.Client(target, { seeds: ['unix:/nonexistent/seed'] });
  try {
    for (let i = 0; i < 2; i += 1) assert.strictEqual(await client._relocate('t'), null);
    const known = client.knownNodes();
    assert.strictEqual(locates, 2);
    assert.strictEqual(known.length, 64);
    assert.deepStrictEqual(known.slice(0, 3), [target, 'unix:/nonexistent/seed', 'unix:/nonexistent/n0']);
    assert.ok(known.every((a) => a.length <= 1024));
  } finally {
    await client.close();
    server.forceShutdown();
    fs.rmSync(dir, { recursive: true, force: true });
  }
});

test('seeds that never answer are asked no longer than the timeout', async () => {
  // Found in review: each was asked for up to 2 s, whatever the timeout.
  const net = require('node:net');
  const dir = tempDir();
  const holes = [];
  const sockets = [];
  for (let i = 0; i < 5; i += 1) {
    // Accepts and never answers.
    const hole = net.createServer((socket) => sockets.push(socket));
    await new Promise((resolve) => hole.listen(path.join(dir, `hole${i}`), resolve));
    holes.push(hole);
  }
  const seeds = holes.map((_, i) => `unix:${path.join(dir, `hole${i}`)}`);
  const client = new ccbeta.Client(`unix:${path.join(dir, 'nobody')}`, { seeds, timeoutMs: 3000 });
  try {
    const start = Date.now();
    assert.strictEqual(await client._relocate('t'), null);
    const took = Date.now() - start;
    console.log(`5 seeds that never answer asked for ${took} ms (timeout 3000 ms)`);
    assert.ok(took < 4500, `${took} ms`);
  } finally {
    await client.close();
    for (const socket of sockets) socket.destroy();
    for (const hole of holes) hole.close();
    fs.rmSync(dir, { recursive: true, force: true });
  }
});

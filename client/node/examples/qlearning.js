#!/usr/bin/env node
'use strict';
// Tabular Q-learning on a chain of 10 states through ccbetad: the agent
// starts at 0, steps left or right, and earns 1 on reaching state 9. The
// Q-table lives in the server under ccBeta; each step is one lockstep apply,
// whose reply carries the new estimate, so the agent keeps an exact mirror of
// its table without reading it back.
//
//   node client/node/examples/qlearning.js --target unix:var/ccbetad.sock
const { parseArgs } = require('node:util');
const ccbeta = require('..');

const { values: args } = parseArgs({
  options: {
    target: { type: 'string', default: '127.0.0.1:50051' },
    episodes: { type: 'string', default: '300' },
    seed: { type: 'string', default: '1997' },
  },
});

const STATES = 10;
const GOAL = STATES - 1;
const ACTIONS = 2; // 0: left, 1: right
const GAMMA = 0.9;
const EPSILON = 0.1;

let rng = Number(args.seed) >>> 0 || 1; // xorshift32: the same run for the same seed
function random() {
  rng ^= rng << 13; rng >>>= 0;
  rng ^= rng >>> 17;
  rng ^= rng << 5; rng >>>= 0;
  return rng / 2 ** 32;
}

function greedy(q, s) {
  const left = q[s * ACTIONS];
  const right = q[s * ACTIONS + 1];
  if (left === right) return random() < 0.5 ? 0 : 1;
  return right > left ? 1 : 0;
}

async function main() {
  const client = new ccbeta.Client(args.target);
  try {
    await client.createTable('node.chain', [STATES, ACTIONS], { description: 'node example: Q-learning on a chain' });
    await client.resetTable('node.chain');
    const table = client.table('node.chain', { producerId: `node-example/${args.seed}` });
    const q = (await table.lookup([...Array(STATES * ACTIONS).keys()])).map((e) => e.estimate);
    let steps = 0;
    for (let episode = 0; episode < Number(args.episodes); episode++) {
      let s = 0;
      for (let t = 0; t < 100 && s !== GOAL; t++, steps++) {
        const a = random() < EPSILON ? (random() < 0.5 ? 0 : 1) : greedy(q, s);
        const next = Math.max(0, Math.min(GOAL, s + (a === 1 ? 1 : -1)));
        const reward = next === GOAL ? 1 : 0;
        const target = next === GOAL ? reward : reward + GAMMA * Math.max(q[next * ACTIONS], q[next * ACTIONS + 1]);
        const key = s * ACTIONS + a;
        const result = await table.apply([key], [target]);
        q[key] = result.estimates[0];
        s = next;
      }
    }
    await table.sync();
    await table.close();
    let policy = '';
    for (let s = 0; s < GOAL; s++) policy += q[s * ACTIONS + 1] > q[s * ACTIONS] ? '>' : '<';
    let s = 0;
    let walk = 0;
    while (s !== GOAL && walk < 100) { s += q[s * ACTIONS + 1] > q[s * ACTIONS] ? 1 : -1; s = Math.max(0, s); walk++; }
    console.log(`${args.episodes} episodes, ${steps} updates`);
    console.log(`V(0) = ${Math.max(q[0], q[1]).toFixed(4)} (exactly ${(GAMMA ** (GOAL - 1)).toFixed(4)} when learned)`);
    console.log(`greedy policy: ${policy}, ${walk} steps to the goal`);
  } finally {
    await client.close();
  }
}

main().catch((err) => {
  console.error(`qlearning: ${err.message}`);
  process.exit(1);
});

// Compiled by `npm test` (tsc, no output): the declarations in index.d.ts
// must describe the calls a TypeScript user writes. A wrong declaration
// fails the build; the @ts-expect-error lines fail it if a bad call compiles.
import { Client, CcbetaError, rule, Entry, BatchResult, TableInfo } from '..';

async function use(): Promise<void> {
  const client = new Client('unix:/run/ccbeta/ccbetad.sock', { timeoutMs: 5000, token: 't' });
  const info: TableInfo = await client.createTable('q', [1024, 4], { rule: rule('ccpersist', { nuSlow: 0.03 }) });
  const n: number = info.entries;
  const entries: Entry[] = await client.lookup('q', [0, 1n]);
  for await (const e of client.scan('q', { startKey: 10 })) void e.estimate;
  for await (const update of client.watch('q', { keys: [1, 2] })) void update.length;
  const q = client.table('q', { producerId: 'robot-1' });
  const r: BatchResult = await q.apply([1, 2], [0.5, 1.5]);
  const stream = client.updateStream('robot-1', { maxRetained: 64 });
  if (stream.full) await stream.room();
  const p: Promise<BatchResult> = stream.addBatch('q', new Uint32Array([1, 2]), new Float64Array([1, 2]));
  await stream.drain({ durable: true });
  await stream.close();
  try {
    await p;
  } catch (err) {
    if (err instanceof CcbetaError) void err.codeName;
  }
  // @ts-expect-error: keys are numbers or BigInts
  await client.lookup('q', ['1']);
  // @ts-expect-error: a rule name the API does not have
  rule('ccbeat');
  // @ts-expect-error: addBatch needs values
  stream.addBatch('q', [1]);
  void n; void entries; void r;
  await client.close();
}
void use;

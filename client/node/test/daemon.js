'use strict';
// Real ccbetad processes for the tests: $CCBETAD, else the repository's
// build (build/server/ccbetad), else ccbetad on PATH. None is a failure,
// never a skip.
const { spawn, execFileSync } = require('node:child_process');
const fs = require('node:fs');
const os = require('node:os');
const path = require('node:path');
const ccbeta = require('..');

function findCcbetad() {
  if (process.env.CCBETAD) return process.env.CCBETAD;
  const built = path.join(__dirname, '..', '..', '..', 'build', 'server', 'ccbetad');
  if (fs.existsSync(built)) return built;
  try {
    return execFileSync('sh', ['-c', 'command -v ccbetad'], { encoding: 'utf8' }).trim();
  } catch {
    throw new Error('no ccbetad: set CCBETAD, build the repository (deploy/build.sh) or install the .deb');
  }
}

const CCBETAD = findCcbetad();

// Removed with everything in them when the test process exits.
const made = [];
process.on('exit', () => {
  for (const dir of made) fs.rmSync(dir, { recursive: true, force: true });
});

function tempDir() {
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'ccbeta-node-'));
  made.push(dir);
  return dir;
}

class Daemon {
  constructor(dir = tempDir(), args = []) {
    this.dir = dir;
    this.target = `unix:${path.join(dir, 'sock')}`;
    this.args = [`--listen=${this.target}`, `--db=${path.join(dir, 'ccbeta.db')}`,
      '--commit_interval=2ms', ...args];
    this.process = null;
  }

  async start(clientOptions = {}) {
    this.process = spawn(CCBETAD, this.args, { stdio: ['ignore', 'ignore', 'pipe'] });
    this.log = '';
    this.process.stderr.on('data', (d) => { this.log += d; });
    this.exited = new Promise((resolve) => this.process.on('exit', (code, signal) => resolve({ code, signal })));
    const until = Date.now() + 30000;
    while (Date.now() < until) {
      const probe = new ccbeta.Client(this.target, { timeoutMs: 500, ...clientOptions });
      try {
        await probe.listTables();
        return this;
      } catch {
        await new Promise((r) => setTimeout(r, 20));
      } finally {
        await probe.close();
      }
    }
    throw new Error(`ccbetad did not start: ${this.log}`);
  }

  async kill() {
    this.process.kill('SIGKILL');
    return this.exited;
  }

  async stop() {
    this.process.kill('SIGTERM');
    return this.exited;
  }
}

module.exports = { Daemon, CCBETAD, tempDir };

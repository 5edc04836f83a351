'use strict';
// Copies the API's .proto from the repository into the package (proto/),
// so that an installed or packed package carries the API it was built for.
const fs = require('node:fs');
const path = require('node:path');

const from = path.join(__dirname, '..', '..', '..', 'proto', 'ccbeta', 'v1', 'ccbeta.proto');
const to = path.join(__dirname, '..', 'proto', 'ccbeta', 'v1', 'ccbeta.proto');
if (!fs.existsSync(from)) {
  if (fs.existsSync(to)) process.exit(0); // an unpacked package: it has its copy
  console.error(`copy-proto: ${from} not found`);
  process.exit(1);
}
fs.mkdirSync(path.dirname(to), { recursive: true });
fs.copyFileSync(from, to);

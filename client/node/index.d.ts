// Types of the ccbeta Node.js client (index.js). The messages follow
// proto/ccbeta/v1/ccbeta.proto with camelCase field names; 64-bit integers
// are numbers (keys, counts and seqs stay below 2**53).

/** A key: a flat index (state * actions + action). A BigInt for keys past 2**53. */
export type Key = number | bigint;

export declare const VERSION: string;
/** The 15 rule names rule() takes, in the API's order. */
export declare const RULES: readonly string[];
/** gRPC status numbers by name: status.NOT_FOUND === 5. */
export declare const status: Readonly<Record<string, number>>;

/** A failed call. */
export declare class CcbetaError extends Error {
  /** The gRPC status number. */
  readonly code: number;
  /** Its name: "NOT_FOUND", "DEADLINE_EXCEEDED", ... */
  readonly codeName: string;
  /** The server's message. */
  readonly details: string;
  /** In a cluster: where the table the call was about is served, when another node serves it. */
  readonly moved: TableLocation | null;
}

/** Where one table is served (ccbeta.proto's TableLocation). */
export interface TableLocation {
  table: string;
  /** Empty from a server not in a cluster: that server. */
  primaryNode: string;
  /** Empty while the primary is not live, or outside a cluster. */
  primaryAddress: string;
  replicaNodes: string[];
  epoch: number;
  /** Of replicaNodes, those in sync (they may take the table over). */
  inSyncNodes: string[];
  /** Each replica's lag in seconds; only the table's primary tells it (empty from other nodes). */
  replicaLag: { nodeId: string; seconds: number }[];
}

export interface LocateResponse {
  locations: TableLocation[];
  /** `draining`: drainNode() marked it (no new tables; its tables move away). */
  nodes: { nodeId: string; address: string; draining: boolean }[];
}

export type RuleName =
  | 'ccbeta' | 'fixed' | 'reducing' | 'harmonic' | 'polynomial' | 'mcclain' | 'stc' | 'kesten'
  | 'idbd' | 'autostep' | 'delta_bar_delta' | 'rmsprop' | 'adam' | 'osa' | 'ccpersist';

/** A rule as the API carries it: one field, the rule's name in camelCase, holding its parameters. */
export type Rule = { [kind: string]: { [parameter: string]: number | string } };

/**
 * Any rule by name, its parameters by name (camelCase or snake_case); unset
 * ones take their defaults (docs/RULES.md). Throws RangeError for an unknown
 * rule or parameter, or fixed without beta.
 */
export declare function rule(kind: RuleName, params?: { [parameter: string]: number | string }): Rule;

export interface TableInfo {
  name: string;
  shape: number[];
  /** Every parameter filled in; `kind` names the rule. */
  rule: Rule & { kind: string };
  initialEstimate: number;
  description: string;
  entries: number;
  totalUpdates: number;
  /** Empty unless the stored table could not be loaded as it was. */
  damage: string;
}

export interface Entry {
  key: number;
  estimate: number;
  beta: number;
  cc: number;
  count: number;
  variance: number;
  ruleState: number[];
}

/** An entry to restore: its full state as scan() gives it (ruleState included, 3 numbers). */
export type RestoreEntry = Partial<Entry> & { key: Key; ruleState: number[] };

export interface ServerInfo {
  version: string;
  revision: string;
  uptimeSeconds: number;
}

export interface BatchResult {
  /** This stream's number for the batch, from 1. */
  batchId: number;
  /** The seq it was applied under. */
  seq: number;
  table: string;
  keys: number[];
  /** Applied, but its results went with a connection: the arrays are empty (Table.apply reads them back). */
  resultLost: boolean;
  /** Per pair, in order. */
  estimates: number[];
  betas: number[];
  ccs: number[];
  counts: number[];
}

export interface TlsOptions {
  /** PEM of the CA that signed the server's certificate (a path or the bytes); unset: the system's CAs. */
  ca?: string | Buffer;
  /** This client's certificate chain and key, for mutual TLS. */
  cert?: string | Buffer;
  key?: string | Buffer;
  /** The name the server's certificate must carry if not the target's host. */
  serverName?: string;
}

export interface ClientOptions {
  /** Each call's deadline in milliseconds (0: none). Default 30000. */
  timeoutMs?: number;
  /** A bearer token sent with every call (ccbetad --tokens). */
  token?: string;
  /** TLS: true for the system's CAs. */
  tls?: boolean | TlsOptions;
  /** false: a call refused for a table another node of a cluster serves throws (`moved` set). */
  followMoved?: boolean;
  /**
   * In a cluster, other nodes' addresses: an update stream whose node stops
   * answering asks them (and the target, and the live nodes they name)
   * where its table is now, and resumes there.
   */
  seeds?: string[];
  /** A keepalive ping after this long without a frame while a call is under way (0: none). Default 10000. */
  keepaliveMs?: number;
  /** How long a ping may go unanswered before the connection is given up. Default 5000. */
  keepaliveTimeoutMs?: number;
}

export interface CreateTableOptions {
  /** Unset: ccBeta with the paper's parameters. */
  rule?: Rule;
  initialEstimate?: number;
  description?: string;
}

export interface ScanOptions {
  startKey?: Key;
  /** 0: to the end. */
  limit?: number;
  timeoutMs?: number;
}

export interface WatchOptions {
  /** Empty: every entry. */
  keys?: Iterable<Key>;
  /** A whole number of milliseconds; 0: the server's 100; below 10: 10. */
  minIntervalMs?: number;
}

export interface UpdateStreamOptions {
  /** Hold each result until its batch is durable. */
  ackWhenDurable?: boolean;
  /** add() closes a batch at this many pairs. Default 4096. */
  maxBatch?: number;
  /** add() sends a gathered batch after this long. Default 2. */
  maxDelayMs?: number;
  /** Batches kept until durable; at this many add() and addBatch() throw RESOURCE_EXHAUSTED. Default 256. */
  maxRetained?: number;
  /** Bytes kept until durable (16 a pair, plus the table's name); past them the same. Default 64 MiB. */
  maxRetainedBytes?: number;
  initialBackoffMs?: number;
  maxBackoffMs?: number;
  /** How long room() and drain() wait. Default 30000. */
  timeoutMs?: number;
  /** The one table the stream writes (OpenSession.table): required in a cluster. */
  table?: string;
}

export declare class Client {
  constructor(target: string, options?: ClientOptions);
  readonly timeoutMs: number;
  /**
   * Closes every stream opened from this client (their unsent batches are dropped and
   * their errors not thrown: drain or close them first), ends open scans and watches,
   * then the channel. Later calls reject CANCELLED.
   */
  close(): Promise<void>;
  serverInfo(): Promise<ServerInfo>;
  /** In a cluster, unary calls refused for a table another node serves are made again there. Default true. */
  followMoved: boolean;
  /** Where the named tables (none: every table) are served, and the cluster's live nodes. */
  locate(tables?: string[]): Promise<LocateResponse>;
  /**
   * The nodes this client asks where a table went when its node stops
   * answering (see `seeds`), in the order it asks them.
   */
  knownNodes(): string[];
  /** Moves `table`'s primary to node `node` of its cluster: its new location. */
  moveTable(table: string, node: string, timeoutMs?: number): Promise<TableLocation>;
  /** Drains node `node` of the cluster (`undo`: ends it); resolves once the mark is in etcd. */
  /** Resolves, once the mark is in etcd, to whether the node was marked drained before. */
  drainNode(node: string, undo?: boolean): Promise<boolean>;
  /** The same configuration again returns the table; another is ALREADY_EXISTS naming the field. */
  createTable(name: string, shape: Iterable<number>, options?: CreateTableOptions): Promise<TableInfo>;
  getTable(name: string): Promise<TableInfo>;
  listTables(): Promise<TableInfo[]>;
  deleteTable(name: string): Promise<void>;
  resetTable(name: string): Promise<TableInfo>;
  lookup(table: string, keys: Iterable<Key>): Promise<Entry[]>;
  scan(table: string, options?: ScanOptions): AsyncGenerator<Entry, void, undefined>;
  /** One array of entries per update: the first state, then what changed. */
  watch(table: string, options?: WatchOptions): AsyncGenerator<Entry[], void, undefined>;
  /** Resolves once what the server received from producerId is durable: its durable seq. */
  sync(producerId?: string, table?: string): Promise<number>;
  /** A consistent copy at `path` in the server's --backup_dir; its size in bytes. */
  backup(path: string): Promise<number>;
  /** Writes entries back as scan() returned them; how many were written. */
  restore(table: string, entries: Iterable<RestoreEntry>): Promise<number>;
  table(name: string, options?: { producerId?: string }): Table;
  updateStream(producerId: string, options?: UpdateStreamOptions): UpdateStream;
}

export declare class Table {
  readonly client: Client;
  readonly name: string;
  get(): Promise<TableInfo>;
  lookup(keys: Iterable<Key>): Promise<Entry[]>;
  scan(options?: ScanOptions): AsyncGenerator<Entry, void, undefined>;
  watch(options?: WatchOptions): AsyncGenerator<Entry[], void, undefined>;
  restore(entries: Iterable<RestoreEntry>): Promise<number>;
  reset(): Promise<TableInfo>;
  /**
   * Lockstep: applies one batch exactly once and resolves to what it did (needs a producerId).
   * DEADLINE_EXCEEDED after timeoutMs: the batch is kept and applied once when the server is
   * back, so do not send it again.
   */
  apply(keys: Iterable<Key>, values: Iterable<number>): Promise<BatchResult>;
  /** Resolves once every batch applied so far is durable. */
  sync(): Promise<void>;
  close(): Promise<void>;
}

export declare class UpdateStream {
  readonly producerId: string;
  readonly durableSeq: number;
  /** Batches kept until durable. */
  readonly retained: number;
  /** Bytes kept until durable: 16 a pair, plus the table's name a batch, gathered pairs included. */
  readonly retainedBytes: number;
  /** True when add() and addBatch() would throw RESOURCE_EXHAUSTED. */
  readonly full: boolean;
  /** Reconnections so far. */
  readonly reconnects: number;
  /** Resolves when a batch can be added; rejects DEADLINE_EXCEEDED after timeoutMs. */
  room(timeoutMs?: number): Promise<void>;
  /**
   * Queues one pair; pairs for one table within maxDelayMs share a batch, and its promise.
   * Throws at once (not a rejection): TypeError or RangeError for a bad argument, a
   * CcbetaError RESOURCE_EXHAUSTED when `full`, the stream's failure once it is closed.
   */
  add(table: string, key: Key, value: number): Promise<BatchResult>;
  /** Queues one batch, applied in order. Throws at once as add() does. */
  addBatch(table: string, keys: Iterable<Key>, values: Iterable<number>): Promise<BatchResult>;
  flush(): void;
  /** Rejects with the first batch error since the last drain, or DEADLINE_EXCEEDED. */
  drain(options?: { durable?: boolean; timeoutMs?: number }): Promise<void>;
  /** Unsent batches are dropped: drain first. */
  close(options?: { throwErrors?: boolean }): Promise<void>;
}

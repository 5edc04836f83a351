// Access control for the Estimators service and the web view: bearer tokens, their roles and
// table prefixes, and the one table saying which role each rpc needs.
//
// A token file (`ccbetad --tokens FILE`) has one token per line:
//
//   # TOKEN                                ROLE   [TABLE-PREFIX]
//   3f7c0a...e1                            admin
//   sha256:9b74c9897bac770ffc029102a200c5de... write  stumpy.
//   5d41402abc4b2a76b9719d911017c592        read
//
// ROLE is `read`, `write` or `admin`; each role can do everything the one
// before it can. A prefix limits the token to tables whose names start with
// it at a name boundary: `robot1` covers robot1, robot1.q, robot1_q and
// robot1-q but not robot10; a prefix ending in a separator (`robot1.`)
// covers what continues it; a final `*` (`robot*`) is a plain string prefix
// (robot, robot1, robot10). A token is 16 to 256 printable ASCII characters without spaces, or
// `sha256:` and the hex SHA-256 of one, so the file need not hold the secret
// itself. Blank lines and lines starting with `#` are ignored.
//
// Clients send `authorization: Bearer TOKEN` in the call metadata. Tokens
// are hashed and compared with every known hash in constant time; no token
// and no hash is ever logged or put in an error message.

#ifndef CCBETA_SERVER_ACCESS_ACCESS_H_
#define CCBETA_SERVER_ACCESS_ACCESS_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace ccbeta::access {

enum class Role { kRead = 0, kWrite = 1, kAdmin = 2 };

// Every rpc of ccbeta.v1.Estimators, and ccbeta.replication.v1's one
// (Replicate: the streams between a cluster's nodes, which may write any
// table).
enum class Rpc {
  kCreateTable,
  kGetTable,
  kListTables,
  kDeleteTable,
  kResetTable,
  kUpdate,
  kLookup,
  kScan,
  kWatch,
  kSync,
  kBackup,
  kRestore,
  kGetServerInfo,
  kLocate,
  kMoveTable,
  kDrainNode,
  kReplicate,
};

// What an rpc touches, for a token's table prefix.
enum class Scope {
  kTable,     // one named table: the name must start with the prefix
  kListed,    // tables it lists: those outside the prefix are left out (named: refused)
  kNone,      // no table's data (Sync)
  kDatabase,  // every table (Backup): only a token without a prefix
};

// The role an rpc needs, what it touches, and its name for error messages.
// This is the one place that decides them.
struct RpcAccess {
  Rpc rpc;
  absl::string_view name;
  Role role;
  Scope scope;
};
const RpcAccess& AccessOf(Rpc rpc);
absl::string_view RoleName(Role role);

// What a token may do.
struct Grant {
  Role role = Role::kRead;
  std::string prefix;  // empty: every table

  bool Covers(absl::string_view table) const;
  // "robot1 or robot1.*, robot1_*, robot1-*", for messages.
  std::string Describe() const;
};

class TokenTable {
 public:
  // Parses a token file's contents. InvalidArgument naming the line for a
  // bad role, prefix or token, or a token listed twice; the message never
  // contains the token.
  static absl::StatusOr<TokenTable> Parse(absl::string_view contents);
  // Reads and parses `path`. FailedPrecondition if other users can read or
  // write the file (chmod 600 or 640 it), NotFound if it is missing.
  static absl::StatusOr<TokenTable> Load(const std::string& path);

  // The grant of `token`, or nullptr for an unknown one. Hashes `token` and
  // compares the hash with every entry, in time independent of which entry
  // matches or how much of it does.
  const Grant* Find(absl::string_view token) const;

  size_t size() const { return entries_.size(); }

 private:
  struct Entry {
    std::array<uint8_t, 32> hash;
    Grant grant;
  };
  std::vector<Entry> entries_;
};

// The token a node sends its peers (`ccbetad --peer_token_file`): the first
// line of the file at `path`, without surrounding whitespace, a token as a
// token file's first field has it (not a sha256: hash). The file must not
// be readable by other users (TokenTable::Load's rule); InvalidArgument for
// an empty first line or a bad token, never with the token in the message.
absl::StatusOr<std::string> LoadToken(const std::string& path);

// Authorization against an optional token table: a service built without
// one lets every call through.
class AccessPolicy {
 public:
  AccessPolicy() = default;  // no tokens: everything allowed
  explicit AccessPolicy(TokenTable tokens) : tokens_(std::move(tokens)), enabled_(true) {}

  bool enabled() const { return enabled_; }

  // The grant for a call whose `authorization` metadata is `header` (empty
  // if absent). Unauthenticated for no token, a header that is not
  // "Bearer TOKEN", or an unknown token. Without tokens, a grant to
  // everything.
  absl::StatusOr<const Grant*> Authenticate(absl::string_view header) const;

  // OK if `grant` has the role `rpc` needs and, for an rpc of one table,
  // covers `table`; PermissionDenied naming the role or the prefix otherwise.
  static absl::Status Authorize(const Grant& grant, Rpc rpc, absl::string_view table);
  // The role part of Authorize alone (Update checks each batch's table).
  static absl::Status AuthorizeRole(const Grant& grant, Rpc rpc);

 private:
  TokenTable tokens_;
  bool enabled_ = false;
  Grant everything_{Role::kAdmin, ""};
};

}  // namespace ccbeta::access

#endif  // CCBETA_SERVER_ACCESS_ACCESS_H_

#include "server/access/access.h"

#include <openssl/crypto.h>
#include <openssl/sha.h>
#include <sys/stat.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <iterator>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "core/table_config.h"

namespace ccbeta::access {
namespace {

constexpr size_t kMinTokenBytes = 16;
constexpr size_t kMaxTokenBytes = 256;
constexpr absl::string_view kHashPrefix = "sha256:";

// The table: every rpc, the role it needs and what it touches.
constexpr RpcAccess kAccess[] = {
    {Rpc::kCreateTable, "CreateTable", Role::kWrite, Scope::kTable},
    {Rpc::kGetTable, "GetTable", Role::kRead, Scope::kTable},
    {Rpc::kListTables, "ListTables", Role::kRead, Scope::kListed},
    {Rpc::kDeleteTable, "DeleteTable", Role::kAdmin, Scope::kTable},
    {Rpc::kResetTable, "ResetTable", Role::kAdmin, Scope::kTable},
    {Rpc::kUpdate, "Update", Role::kWrite, Scope::kTable},
    {Rpc::kLookup, "Lookup", Role::kRead, Scope::kTable},
    {Rpc::kScan, "Scan", Role::kRead, Scope::kTable},
    {Rpc::kWatch, "Watch", Role::kRead, Scope::kTable},
    {Rpc::kSync, "Sync", Role::kWrite, Scope::kNone},
    {Rpc::kBackup, "Backup", Role::kAdmin, Scope::kDatabase},
    {Rpc::kRestore, "Restore", Role::kAdmin, Scope::kTable},
    {Rpc::kGetServerInfo, "GetServerInfo", Role::kRead, Scope::kNone},
    {Rpc::kLocate, "Locate", Role::kRead, Scope::kListed},
    {Rpc::kMoveTable, "MoveTable", Role::kAdmin, Scope::kTable},
    {Rpc::kDrainNode, "DrainNode", Role::kAdmin, Scope::kDatabase},
    {Rpc::kReplicate, "Replicate", Role::kAdmin, Scope::kDatabase},
};

std::array<uint8_t, 32> Sha256(absl::string_view bytes) {
  std::array<uint8_t, 32> hash;
  SHA256(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), hash.data());
  return hash;
}

int HexValue(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// The hash a token file's first field stands for.
absl::StatusOr<std::array<uint8_t, 32>> TokenHash(absl::string_view field) {
  if (absl::StartsWith(field, kHashPrefix)) {
    const absl::string_view hex = field.substr(kHashPrefix.size());
    std::array<uint8_t, 32> hash;
    if (hex.size() != 2 * hash.size()) {
      return absl::InvalidArgumentError("a sha256: token needs 64 hex digits after the colon");
    }
    for (size_t i = 0; i < hash.size(); ++i) {
      const int hi = HexValue(hex[2 * i]), lo = HexValue(hex[2 * i + 1]);
      if (hi < 0 || lo < 0) {
        return absl::InvalidArgumentError("a sha256: token has a character that is not hex");
      }
      hash[i] = static_cast<uint8_t>(hi * 16 + lo);
    }
    return hash;
  }
  if (field.size() < kMinTokenBytes || field.size() > kMaxTokenBytes) {
    return absl::InvalidArgumentError(absl::StrCat("a token must be ", kMinTokenBytes, " to ",
                                                   kMaxTokenBytes, " characters long, this one is ",
                                                   field.size()));
  }
  for (char c : field) {
    if (c < 0x21 || c > 0x7e) {
      return absl::InvalidArgumentError("a token must be printable ASCII without spaces");
    }
  }
  return Sha256(field);
}

absl::StatusOr<Role> ParseRole(absl::string_view name) {
  if (name == "read") return Role::kRead;
  if (name == "write") return Role::kWrite;
  if (name == "admin") return Role::kAdmin;
  // Not echoed: a line with its fields swapped would put the token here.
  return absl::InvalidArgumentError(absl::StrCat(
      "the second field (", name.size(), " characters) is not a role: read, write or admin"));
}

}  // namespace

// The table is indexed by the enum: every rpc once, in declaration order.
constexpr bool InEnumOrder() {
  for (size_t i = 0; i < std::size(kAccess); ++i) {
    if (static_cast<size_t>(kAccess[i].rpc) != i) return false;
  }
  return std::size(kAccess) == static_cast<size_t>(Rpc::kReplicate) + 1;
}
static_assert(InEnumOrder(), "kAccess must list every Rpc once, in the enum's order");

const RpcAccess& AccessOf(Rpc rpc) { return kAccess[static_cast<size_t>(rpc)]; }

absl::string_view RoleName(Role role) {
  switch (role) {
    case Role::kRead:
      return "read";
    case Role::kWrite:
      return "write";
    case Role::kAdmin:
      return "admin";
  }
  return "?";
}

bool Grant::Covers(absl::string_view table) const {
  if (prefix.empty()) return true;
  if (prefix.back() == '*') {
    return absl::StartsWith(table, absl::string_view(prefix).substr(0, prefix.size() - 1));
  }
  if (!absl::StartsWith(table, prefix)) return false;
  // At a name boundary: the whole name, a prefix that ends in a separator,
  // or a separator next ("robot1" covers robot1.q, not robot10).
  auto separator = [](char c) { return c == '.' || c == '_' || c == '-'; };
  return table.size() == prefix.size() || separator(prefix.back()) ||
         separator(table[prefix.size()]);
}

std::string Grant::Describe() const {
  if (prefix.empty()) return "anything";
  if (prefix.back() == '*') return absl::StrCat("\"", prefix, "\"");
  const char last = prefix.back();
  if (last == '.' || last == '_' || last == '-') return absl::StrCat("\"", prefix, "*\"");
  return absl::StrCat("\"", prefix, "\" or \"", prefix, ".*\", \"", prefix, "_*\", \"", prefix,
                      "-*\"");
}

absl::StatusOr<TokenTable> TokenTable::Parse(absl::string_view contents) {
  TokenTable table;
  std::vector<int> lines;  // the line each entry came from
  int number = 0;
  for (absl::string_view line : absl::StrSplit(contents, '\n')) {
    ++number;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line[0] == '#') continue;
    const std::vector<absl::string_view> fields =
        absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
    auto bad = [number](absl::string_view why) {
      return absl::InvalidArgumentError(absl::StrCat("token file line ", number, ": ", why));
    };
    if (fields.size() < 2 || fields.size() > 3) {
      return bad(absl::StrCat("expected TOKEN ROLE [TABLE-PREFIX], found ", fields.size(),
                              fields.size() == 1 ? " field" : " fields"));
    }
    absl::StatusOr<std::array<uint8_t, 32>> hash = TokenHash(fields[0]);
    if (!hash.ok()) return bad(hash.status().message());
    absl::StatusOr<Role> role = ParseRole(fields[1]);
    if (!role.ok()) return bad(role.status().message());
    Entry entry{*hash, Grant{*role, ""}};
    if (fields.size() == 3) {
      // Any start of a valid table name is itself a valid name; a final '*'
      // asks for a plain string prefix.
      absl::string_view prefix = fields[2];
      if (absl::EndsWith(prefix, "*")) prefix.remove_suffix(1);
      if (absl::Status s = ValidateTableName(prefix); !s.ok()) {
        return bad(absl::StrCat(
            "the table prefix is not the start of a table name (lowercase letters, digits, "
            "'.', '_', '-'; a final '*' for any continuation): ",
            s.message()));
      }
      entry.grant.prefix = std::string(fields[2]);
    }
    for (size_t i = 0; i < table.entries_.size(); ++i) {
      if (table.entries_[i].hash == entry.hash) {
        return bad(absl::StrCat("the same token as line ", lines[i]));
      }
    }
    table.entries_.push_back(std::move(entry));
    lines.push_back(number);
  }
  return table;
}

namespace {

// The contents of a file of secrets: a regular file that other users can
// neither read nor write.
absl::StatusOr<std::string> ReadSecretFile(const std::string& path) {
  struct stat st;
  if (stat(path.c_str(), &st) != 0) {
    const std::string why = std::strerror(errno);
    return errno == ENOENT
               ? absl::NotFoundError(absl::StrCat("token file ", path, ": ", why))
               : absl::FailedPreconditionError(absl::StrCat("token file ", path, ": ", why));
  }
  if (!S_ISREG(st.st_mode)) {
    return absl::FailedPreconditionError(absl::StrCat("token file ", path, " is not a file"));
  }
  if ((st.st_mode & (S_IROTH | S_IWOTH)) != 0) {
    return absl::FailedPreconditionError(absl::StrCat(
        "token file ", path, " can be read or written by every user: chmod 600 (or 640) it"));
  }
  std::ifstream in(path, std::ios::binary);
  std::stringstream contents;
  contents << in.rdbuf();
  if (!in) {
    return absl::FailedPreconditionError(absl::StrCat("cannot read token file ", path));
  }
  return contents.str();
}

}  // namespace

absl::StatusOr<TokenTable> TokenTable::Load(const std::string& path) {
  absl::StatusOr<std::string> contents = ReadSecretFile(path);
  if (!contents.ok()) return contents.status();
  absl::StatusOr<TokenTable> table = Parse(*contents);
  if (!table.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", table.status().message()));
  }
  return table;
}

absl::StatusOr<std::string> LoadToken(const std::string& path) {
  absl::StatusOr<std::string> contents = ReadSecretFile(path);
  if (!contents.ok()) return contents.status();
  const absl::string_view all = *contents;
  const std::string token(absl::StripAsciiWhitespace(all.substr(0, all.find('\n'))));
  if (token.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("token file ", path, ": its first line is empty"));
  }
  if (absl::StartsWith(token, kHashPrefix)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "token file ", path, ": holds a sha256: hash, which can only check a token, not be sent"));
  }
  if (absl::StatusOr<std::array<uint8_t, 32>> hash = TokenHash(token); !hash.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("token file ", path, ": ", hash.status().message()));
  }
  return token;
}

const Grant* TokenTable::Find(absl::string_view token) const {
  const std::array<uint8_t, 32> hash = Sha256(token);
  const Grant* found = nullptr;
  // Every entry is compared, whole: no early exit on a match or a mismatch.
  for (const Entry& e : entries_) {
    const bool match = CRYPTO_memcmp(e.hash.data(), hash.data(), hash.size()) == 0;
    if (match) found = &e.grant;
  }
  return found;
}

absl::StatusOr<const Grant*> AccessPolicy::Authenticate(absl::string_view header) const {
  if (!enabled_) return &everything_;
  if (header.empty()) {
    return absl::UnauthenticatedError(
        "this server needs a token: send call metadata \"authorization: Bearer TOKEN\"");
  }
  constexpr absl::string_view kScheme = "bearer ";
  if (header.size() <= kScheme.size() ||
      !absl::EqualsIgnoreCase(header.substr(0, kScheme.size()), kScheme)) {
    return absl::UnauthenticatedError("the authorization metadata must be \"Bearer TOKEN\"");
  }
  const Grant* grant =
      tokens_.Find(absl::StripLeadingAsciiWhitespace(header.substr(kScheme.size())));
  if (grant == nullptr) return absl::UnauthenticatedError("unknown token");
  return grant;
}

absl::Status AccessPolicy::AuthorizeRole(const Grant& grant, Rpc rpc) {
  const RpcAccess& access = AccessOf(rpc);
  if (grant.role < access.role) {
    return absl::PermissionDeniedError(
        absl::StrCat(access.name, " needs the ", RoleName(access.role),
                     " role; this token has the ", RoleName(grant.role), " role"));
  }
  return absl::OkStatus();
}

absl::Status AccessPolicy::Authorize(const Grant& grant, Rpc rpc, absl::string_view table) {
  if (absl::Status s = AuthorizeRole(grant, rpc); !s.ok()) return s;
  const RpcAccess& access = AccessOf(rpc);
  // A listing names no table (those outside are left out); one that names
  // a table outside the prefix is refused like a call about that table.
  const bool named =
      access.scope == Scope::kTable || (access.scope == Scope::kListed && !table.empty());
  if (named && !grant.Covers(table)) {
    return absl::PermissionDeniedError(absl::StrCat(
        "this token is limited to tables named ", grant.Describe()));
  }
  if (access.scope == Scope::kDatabase && !grant.prefix.empty()) {
    return absl::PermissionDeniedError(
        absl::StrCat(access.name, " copies every table: it needs a token without a table prefix"));
  }
  return absl::OkStatus();
}

}  // namespace ccbeta::access

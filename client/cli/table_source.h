// Where the read-only commands of `ccbeta` (tables, describe, get, top,
// dump) read from: a running server, or a database file (`ccbeta inspect`).

#ifndef CCBETA_CLIENT_CLI_TABLE_SOURCE_H_
#define CCBETA_CLIENT_CLI_TABLE_SOURCE_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "ccbeta/v1/ccbeta.pb.h"

namespace ccbeta {
class Client;
}

namespace ccbeta::cli {

class TableSource {
 public:
  virtual ~TableSource() = default;
  virtual absl::StatusOr<std::vector<v1::Table>> ListTables() = 0;
  virtual absl::StatusOr<v1::Table> GetTable(const std::string& name) = 0;
  virtual absl::StatusOr<std::vector<v1::Entry>> Lookup(const std::string& table,
                                                        absl::Span<const uint64_t> keys) = 0;
  // Calls `page` with the entries in key order, a page at a time.
  virtual absl::Status Scan(const std::string& table,
                            const std::function<void(const v1::ScanResponse&)>& page) = 0;
};

// Forwards to a server through `client` (which must outlive it).
std::unique_ptr<TableSource> ServerSource(Client* client);

// Reads the database file at `path`, opened read-only and never modified.
// NotFound, or FailedPrecondition for a file that is not a ccbeta database.
absl::StatusOr<std::unique_ptr<TableSource>> FileSource(const std::string& path);

}  // namespace ccbeta::cli

#endif  // CCBETA_CLIENT_CLI_TABLE_SOURCE_H_

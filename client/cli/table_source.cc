#include "client/cli/table_source.h"

#include "client/client.h"
#include "core/registry.h"
#include "server/service/proto_convert.h"
#include "server/store/estimator_store.h"

namespace ccbeta::cli {
namespace {

class Server final : public TableSource {
 public:
  explicit Server(Client* client) : client_(client) {}
  absl::StatusOr<std::vector<v1::Table>> ListTables() override { return client_->ListTables(); }
  absl::StatusOr<v1::Table> GetTable(const std::string& name) override {
    return client_->GetTable(name);
  }
  absl::StatusOr<std::vector<v1::Entry>> Lookup(const std::string& table,
                                                absl::Span<const uint64_t> keys) override {
    return client_->Lookup(table, keys);
  }
  absl::Status Scan(const std::string& table,
                    const std::function<void(const v1::ScanResponse&)>& page) override {
    return client_->Scan(table, 0, 0, page);
  }

 private:
  Client* const client_;
};

// The whole database loaded into a registry, as ccbetad would load it.
class File final : public TableSource {
 public:
  explicit File(std::unique_ptr<EstimatorRegistry> registry) : registry_(std::move(registry)) {}
  absl::StatusOr<std::vector<v1::Table>> ListTables() override {
    std::vector<v1::Table> out;
    for (const TableInfo& info : registry_->ListTables()) {
      service::TableToProto(info, &out.emplace_back());
    }
    return out;
  }
  absl::StatusOr<v1::Table> GetTable(const std::string& name) override {
    absl::StatusOr<TableInfo> info = registry_->GetTable(name);
    if (!info.ok()) return info.status();
    v1::Table t;
    service::TableToProto(*info, &t);
    return t;
  }
  absl::StatusOr<std::vector<v1::Entry>> Lookup(const std::string& table,
                                                absl::Span<const uint64_t> keys) override {
    absl::StatusOr<std::vector<EntryState>> states = registry_->Lookup(table, keys);
    if (!states.ok()) return states.status();
    std::vector<v1::Entry> out(keys.size());
    for (size_t i = 0; i < keys.size(); ++i) service::EntryToProto(keys[i], (*states)[i], &out[i]);
    return out;
  }
  absl::Status Scan(const std::string& table,
                    const std::function<void(const v1::ScanResponse&)>& page) override {
    constexpr uint64_t kPage = 4096;
    for (uint64_t first = 0;; first += kPage) {
      absl::StatusOr<std::vector<EntryState>> states = registry_->Read(table, first, kPage);
      if (!states.ok()) {
        // Past the end after at least one page is the end of the table.
        return first > 0 && absl::IsOutOfRange(states.status()) ? absl::OkStatus()
                                                                : states.status();
      }
      v1::ScanResponse response;
      for (size_t i = 0; i < states->size(); ++i) {
        service::EntryToProto(first + i, (*states)[i], response.add_entries());
      }
      page(response);
    }
  }

 private:
  std::unique_ptr<EstimatorRegistry> registry_;
};

}  // namespace

std::unique_ptr<TableSource> ServerSource(Client* client) {
  return std::make_unique<Server>(client);
}

absl::StatusOr<std::unique_ptr<TableSource>> FileSource(const std::string& path) {
  store::EstimatorStore::Options options;
  options.path = path;
  options.read_only = true;
  absl::StatusOr<std::unique_ptr<store::EstimatorStore>> store =
      store::EstimatorStore::Open(options);
  if (!store.ok()) return store.status();
  EstimatorRegistry::Limits limits;
  limits.max_entries_per_table = uint64_t{1} << 32;  // whatever the file holds
  limits.max_tables = 1 << 20;
  auto registry = std::make_unique<EstimatorRegistry>(limits);
  if (absl::Status s = (*store)->LoadInto(*registry); !s.ok()) return s;
  return std::unique_ptr<TableSource>(std::make_unique<File>(std::move(registry)));
}

}  // namespace ccbeta::cli

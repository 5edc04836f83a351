#include "server/web/web_api.h"

#include <algorithm>
#include <limits>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "core/table_json.h"
#include "nlohmann/json.hpp"

namespace ccbeta::web {
namespace {

using json = nlohmann::json;

// Bytes that are not UTF-8 (a table name or path echoed in a message) become
// U+FFFD instead of throwing.
Response Json(int status, const json& body) {
  return {status, "application/json", body.dump(-1, ' ', false, json::error_handler_t::replace)};
}

Response Error(int status, absl::string_view message) {
  return Json(status, json{{"error", std::string(message)}});
}

// The HTTP status for a failed registry or access call.
Response FromStatus(const absl::Status& s) {
  switch (s.code()) {
    case absl::StatusCode::kNotFound:
      return Error(404, s.message());
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kOutOfRange:
      return Error(400, s.message());
    case absl::StatusCode::kUnauthenticated:
      return Error(401, s.message());
    case absl::StatusCode::kPermissionDenied:
      return Error(403, s.message());
    default:
      return Error(500, s.message());
  }
}

// "a=1&b=2" into named unsigned numbers; every name must be in `allowed`.
absl::StatusOr<std::vector<std::pair<std::string, uint64_t>>> ParseQuery(
    const std::string& query, std::initializer_list<absl::string_view> allowed) {
  std::vector<std::pair<std::string, uint64_t>> out;
  for (absl::string_view item : absl::StrSplit(query, '&', absl::SkipEmpty())) {
    std::pair<absl::string_view, absl::string_view> kv =
        absl::StrSplit(item, absl::MaxSplits('=', 1));
    if (std::find(allowed.begin(), allowed.end(), kv.first) == allowed.end()) {
      return absl::InvalidArgumentError(absl::StrCat("unknown parameter \"", kv.first, "\""));
    }
    uint64_t value = 0;
    if (!absl::SimpleAtoi(kv.second, &value)) {
      return absl::InvalidArgumentError(
          absl::StrCat(kv.first, " must be a non-negative integer, got \"", kv.second, "\""));
    }
    out.emplace_back(std::string(kv.first), value);
  }
  return out;
}

std::optional<uint64_t> Get(const std::vector<std::pair<std::string, uint64_t>>& params,
                            absl::string_view name) {
  for (const auto& [k, v] : params) {
    if (k == name) return v;
  }
  return std::nullopt;
}

}  // namespace

bool WebApi::Handles(absl::string_view path) { return absl::StartsWith(path, "/api/"); }

Response WebApi::Handle(const Request& request) const {
  // Nothing a request holds may take the server down: whatever a handler
  // throws (out of memory for a huge answer included) is this request's 500.
  try {
    return Route(request);
  } catch (const std::exception& e) {
    return Error(500, absl::StrCat("internal error: ", e.what()));
  } catch (...) {
    return Error(500, "internal error");
  }
}

Response WebApi::Route(const Request& request) const {
  if (request.method != "GET") return Error(405, "the web API is read-only: GET only");
  absl::StatusOr<const access::Grant*> grant = access_->Authenticate(request.authorization);
  if (!grant.ok()) return FromStatus(grant.status());
  // /api/tables, /api/tables/NAME, /api/tables/NAME/{entries,changes}.
  std::vector<std::string> parts = absl::StrSplit(request.path, '/', absl::SkipEmpty());
  if (parts.size() < 2 || parts[0] != "api" || parts[1] != "tables" || parts.size() > 4) {
    return Error(404, absl::StrCat("no such path: ", request.path));
  }
  if (parts.size() == 2) return Tables(**grant);
  const std::string& name = parts[2];
  if (parts.size() == 3) return Table(**grant, name);
  if (parts[3] == "entries") return Entries(**grant, name, request.query);
  if (parts[3] == "changes") return Changes(**grant, name, request.query);
  return Error(404, absl::StrCat("no such path: ", request.path));
}

std::map<std::string, TablePlace> WebApi::Places() const {
  return locator_ ? locator_() : std::map<std::string, TablePlace>();
}

nlohmann::ordered_json WebApi::Describe(const TableInfo& info,
                                        const std::map<std::string, TablePlace>& places) const {
  nlohmann::ordered_json out = TableJson(info);
  if (!locator_) return out;
  auto it = places.find(info.config.name);
  if (it == places.end()) {
    out["placement"] = nullptr;  // a copy placed nowhere: not served
    return out;
  }
  const TablePlace& p = it->second;
  out["placement"] = {{"primary_node", p.primary_node},   {"primary_address", p.primary_address},
                      {"replica_nodes", p.replica_nodes}, {"epoch", p.epoch},
                      {"served_here", p.served_here},     {"replica_here", p.replica_here}};
  return out;
}

Response WebApi::Tables(const access::Grant& grant) const {
  const std::map<std::string, TablePlace> places = Places();
  json tables = json::array();
  for (const TableInfo& info : registry_->ListTables()) {
    if (grant.Covers(info.config.name)) tables.push_back(json(Describe(info, places)));
  }
  return Json(200, tables);
}

Response WebApi::Table(const access::Grant& grant, const std::string& name) const {
  if (absl::Status s = access::AccessPolicy::Authorize(grant, access::Rpc::kGetTable, name);
      !s.ok()) {
    return FromStatus(s);
  }
  absl::StatusOr<TableInfo> info = registry_->GetTable(name);
  if (!info.ok()) return FromStatus(info.status());
  // The summary, over the entries updated at least once, read a slice at a
  // time so that no lock is held for a whole large table.
  uint64_t updated = 0, max_count = 0;
  double min_estimate = 0, max_estimate = 0, sum_estimate = 0, sum_beta = 0;
  constexpr uint64_t kSlice = 1 << 16;
  for (uint64_t first = 0; first < info->entries; first += kSlice) {
    absl::StatusOr<std::vector<EntryState>> slice =
        registry_->Read(name, first, std::min(kSlice, info->entries - first));
    if (!slice.ok()) return FromStatus(slice.status());  // deleted meanwhile
    for (const EntryState& e : *slice) {
      if (e.count == 0) continue;
      if (updated == 0 || e.estimate < min_estimate) min_estimate = e.estimate;
      if (updated == 0 || e.estimate > max_estimate) max_estimate = e.estimate;
      ++updated;
      sum_estimate += e.estimate;
      sum_beta += e.beta;
      max_count = std::max(max_count, e.count);
    }
  }
  json out = Describe(*info, Places());
  json summary{{"entries_updated", updated}, {"max_updates", max_count}};
  if (updated > 0) {
    const double n = static_cast<double>(updated);
    summary["estimate_min"] = min_estimate;
    summary["estimate_max"] = max_estimate;
    summary["estimate_mean"] = sum_estimate / n;
    summary["beta_mean"] = sum_beta / n;
  }
  out["summary"] = summary;
  return Json(200, out);
}

Response WebApi::Entries(const access::Grant& grant, const std::string& name,
                         const std::string& query) const {
  if (absl::Status s = access::AccessPolicy::Authorize(grant, access::Rpc::kScan, name);
      !s.ok()) {
    return FromStatus(s);
  }
  auto params = ParseQuery(query, {"from", "count"});
  if (!params.ok()) return FromStatus(params.status());
  absl::StatusOr<TableInfo> info = registry_->GetTable(name);
  if (!info.ok()) return FromStatus(info.status());
  const uint64_t from = Get(*params, "from").value_or(0);
  if (from >= info->entries) {
    return Error(400, absl::StrCat("from (", from, ") must be below the table's ", info->entries,
                                   " entries"));
  }
  const uint64_t count =
      Get(*params, "count").value_or(std::min(info->entries - from, kMaxEntries));
  if (count == 0 || count > kMaxEntries) {
    return Error(400, absl::StrCat("count must be in [1, ", kMaxEntries, "], got ", count));
  }
  if (count > info->entries - from) {
    return Error(400, absl::StrCat("from + count (", from + count, ") passes the table's ",
                                   info->entries, " entries"));
  }
  absl::StatusOr<std::vector<EntryState>> entries = registry_->Read(name, from, count);
  if (!entries.ok()) return FromStatus(entries.status());
  std::vector<double> estimate, beta, cc;
  std::vector<uint64_t> updates;
  for (const EntryState& e : *entries) {
    estimate.push_back(e.estimate);
    beta.push_back(e.beta);
    cc.push_back(e.cc);
    updates.push_back(e.count);
  }
  return Json(200, json{{"table", name},
                        {"from", from},
                        {"estimate", estimate},
                        {"beta", beta},
                        {"updates", updates},
                        {"cc", cc}});
}

Response WebApi::Changes(const access::Grant& grant, const std::string& name,
                         const std::string& query) const {
  if (absl::Status s = access::AccessPolicy::Authorize(grant, access::Rpc::kWatch, name);
      !s.ok()) {
    return FromStatus(s);
  }
  auto params = ParseQuery(query, {"since"});
  if (!params.ok()) return FromStatus(params.status());
  absl::StatusOr<EstimatorRegistry::Changes> changes =
      registry_->ChangedSince(name, Get(*params, "since").value_or(0), {}, kMaxEntries);
  if (!changes.ok()) return FromStatus(changes.status());
  json out{{"table", name}, {"version", changes->version}};
  if (changes->too_many || changes->entries.size() > kMaxEntries) {
    // Too many to send: the page reloads the table by ranges instead.
    out["too_many"] = true;
    return Json(200, out);
  }
  std::vector<uint64_t> keys, updates;
  std::vector<double> estimate, beta;
  for (const auto& [key, e] : changes->entries) {
    keys.push_back(key);
    estimate.push_back(e.estimate);
    beta.push_back(e.beta);
    updates.push_back(e.count);
  }
  out["keys"] = keys;
  out["estimate"] = estimate;
  out["beta"] = beta;
  out["updates"] = updates;
  return Json(200, out);
}

}  // namespace ccbeta::web

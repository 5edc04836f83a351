// libFuzzer target: the request validation and apply path. The input is a
// sequence of requests, each a type byte, a length byte and that many bytes
// parsed as the request's protobuf (CreateTable's Table, an UpdateBatch, a
// RestoreRequest, a LookupRequest, a table name to reset or delete) by the
// service's own parser (`service::ParseMessage`, from a gRPC byte buffer),
// run against a registry that starts with three tables, the way the service
// runs them. Each parse must agree with protobuf's, and a refusal be
// INVALID_ARGUMENT naming the message. After every request:
//  - every number of every entry is finite (no request may make an entry
//    infinite or NaN; a stored one would stop the database from loading);
//  - a request that failed changed nothing, bit for bit;
//  - each table's total_updates is the sum of its entries' counts.
// A failure aborts, and libFuzzer keeps the input.

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include <grpcpp/support/byte_buffer.h>
#include <grpcpp/support/slice.h>

#include <memory>

#include "absl/strings/match.h"
#include "ccbeta/v1/ccbeta.pb.h"
#include "core/registry.h"
#include "google/protobuf/stubs/logging.h"
#include "server/service/proto_convert.h"
#include "server/service/raw_call.h"

namespace ccbeta {
namespace {

void Check(bool ok, const char* what) {
  if (!ok) {
    std::fprintf(stderr, "request_fuzzer: invariant broken: %s\n", what);
    std::abort();
  }
}

// `data` parsed as the service parses a request. It must agree with
// protobuf's own parse, to the same message, and a refusal must be
// INVALID_ARGUMENT naming the message's type.
bool Parse(const uint8_t* data, size_t size, google::protobuf::Message* message) {
  grpc::Slice slice(data, size);
  grpc::ByteBuffer bytes(&slice, 1);
  const absl::Status parsed = service::ParseMessage(bytes, message);
  std::unique_ptr<google::protobuf::Message> direct(message->New());
  bool direct_ok;
  {
    google::protobuf::LogSilencer quiet;  // its UTF-8 complaints
    direct_ok = direct->ParseFromArray(data, static_cast<int>(size));
  }
  Check(parsed.ok() == direct_ok, "ParseMessage accepts exactly what protobuf accepts");
  if (!parsed.ok()) {
    Check(parsed.code() == absl::StatusCode::kInvalidArgument &&
              absl::StrContains(parsed.message(), message->GetDescriptor()->full_name()),
          "a refusal is INVALID_ARGUMENT naming the message");
    return false;
  }
  Check(direct->SerializeAsString() == message->SerializeAsString(),
        "ParseMessage reads the same message as protobuf");
  return true;
}

// Every table's configuration, totals and entries, as bytes.
std::string Snapshot(const EstimatorRegistry& registry) {
  std::string out;
  for (const TableInfo& t : registry.ListTables()) {
    out += t.config.name;
    out.append(reinterpret_cast<const char*>(&t.total_updates), sizeof t.total_updates);
    absl::StatusOr<std::vector<EntryState>> all = registry.Read(t.config.name, 0, t.entries);
    Check(all.ok(), "a listed table can be read");
    out.append(reinterpret_cast<const char*>(all->data()), all->size() * sizeof(EntryState));
  }
  return out;
}

void CheckInvariants(const EstimatorRegistry& registry) {
  for (const TableInfo& t : registry.ListTables()) {
    absl::StatusOr<std::vector<EntryState>> all = registry.Read(t.config.name, 0, t.entries);
    Check(all.ok(), "a listed table can be read");
    uint64_t counts = 0;
    for (const EntryState& e : *all) {
      for (double v : {e.estimate, e.beta, e.cc, e.variance, e.rule_state[0], e.rule_state[1],
                       e.rule_state[2]}) {
        Check(std::isfinite(v), "every number of every entry is finite");
      }
      counts += e.count;
    }
    Check(counts == t.total_updates, "total_updates is the sum of the counts");
  }
}

// One request; true if it succeeded (a duplicate batch counts as success).
bool Run(EstimatorRegistry& registry, uint8_t type, const uint8_t* data, size_t size,
         uint64_t* next_seq) {
  switch (type % 6) {
    case 0: {
      v1::Table table;
      if (!Parse(data, size, &table)) return false;
      absl::StatusOr<TableConfig> config = service::ConfigFromProto(table);
      return config.ok() && registry.CreateTable(*config).ok();
    }
    case 1:
    case 2: {  // the hot path, twice as often
      v1::UpdateBatch batch;
      if (!Parse(data, size, &batch)) return false;
      // Mostly the next seq, so batches get past the sequence check.
      const uint64_t seq = type % 6 == 1 ? *next_seq : batch.seq();
      const int n = batch.keys_size();
      std::vector<double> estimates, betas, ccs;
      std::vector<uint64_t> counts;
      UpdateOutputs outputs;
      if (batch.values_size() == n) {
        estimates.resize(n);
        betas.resize(n);
        ccs.resize(n);
        counts.resize(n);
        outputs = {absl::MakeSpan(estimates), absl::MakeSpan(betas), absl::MakeSpan(ccs),
                   absl::MakeSpan(counts)};
      }
      absl::StatusOr<EstimatorRegistry::Disposition> done = registry.ApplyBatch(
          "fuzz", seq, batch.table(),
          absl::MakeConstSpan(reinterpret_cast<const uint64_t*>(batch.keys().data()),
                              static_cast<size_t>(n)),
          absl::MakeConstSpan(batch.values().data(), static_cast<size_t>(batch.values_size())),
          outputs);
      if (done.ok() && *done == EstimatorRegistry::Disposition::kApplied) {
        ++*next_seq;
        for (int i = 0; i < n; ++i) {
          Check(std::isfinite(estimates[i]) && std::isfinite(betas[i]) && std::isfinite(ccs[i]),
                "every reported estimate, beta and cc is finite");
        }
      }
      return done.ok();
    }
    case 3: {
      v1::RestoreRequest request;
      if (!Parse(data, size, &request)) return false;
      std::vector<std::pair<uint64_t, EntryState>> entries;
      for (const v1::Entry& e : request.entries()) {
        absl::StatusOr<std::pair<uint64_t, EntryState>> entry = service::EntryFromProto(e);
        if (!entry.ok()) return false;
        entries.push_back(*entry);
      }
      return registry.RestoreEntries(request.table(), entries).ok();
    }
    case 4: {
      v1::LookupRequest request;
      if (!Parse(data, size, &request)) return false;
      absl::StatusOr<std::vector<EntryState>> got = registry.Lookup(
          request.table(),
          absl::MakeConstSpan(reinterpret_cast<const uint64_t*>(request.keys().data()),
                              static_cast<size_t>(request.keys_size())));
      if (got.ok())
        Check(got->size() == static_cast<size_t>(request.keys_size()), "a state per key");
      return false;  // reads change nothing either way
    }
    default: {
      const std::string name(reinterpret_cast<const char*>(data), size);
      return (size % 2 == 0 ? registry.ResetTable(name).status() : registry.DeleteTable(name)).ok();
    }
  }
}

}  // namespace
}  // namespace ccbeta

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace ccbeta;
  service::CaptureParseLogs();  // as ccbetad does
  EstimatorRegistry::Limits limits;
  limits.max_entries_per_table = 1 << 12;
  limits.max_tables = 6;
  EstimatorRegistry registry(limits);
  TableConfig q, f, r;
  q.name = "q";
  q.shape = {16, 4};
  f.name = "f";
  f.shape = {100};
  f.rule = *FixedRule::Create(0.25);
  r.name = "r";
  r.shape = {8};
  CcBetaRule::Params raw;
  raw.k = 1.0;
  raw.normalisation = CcBetaRule::Normalisation::kRaw;
  r.rule = *CcBetaRule::Create(raw);
  for (const TableConfig* c : {&q, &f, &r}) Check(registry.CreateTable(*c).ok(), "setup");
  uint64_t next_seq = 1;
  size_t at = 0;
  while (at + 2 <= size) {
    const uint8_t type = data[at];
    const size_t length = std::min<size_t>(data[at + 1], size - at - 2);
    const std::string before = Snapshot(registry);
    const bool ok = Run(registry, type, data + at + 2, length, &next_seq);
    if (!ok) Check(Snapshot(registry) == before, "a failed request changes nothing");
    CheckInvariants(registry);
    at += 2 + length;
  }
  return 0;
}

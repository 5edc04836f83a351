// Writes request_fuzzer's seed inputs into a folder: one file per kind of
// request sequence, in the fuzzer's format (type byte, length byte, bytes).
//
//   request_seeds DIR

#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "ccbeta/v1/ccbeta.pb.h"

namespace {

void Add(std::string* out, int type, const google::protobuf::MessageLite& m) {
  const std::string bytes = m.SerializeAsString();
  if (bytes.size() > 255) return;
  out->push_back(static_cast<char>(type));
  out->push_back(static_cast<char>(bytes.size()));
  *out += bytes;
}

ccbeta::v1::UpdateBatch Batch(const std::string& table, std::vector<uint64_t> keys,
                              std::vector<double> values) {
  ccbeta::v1::UpdateBatch b;
  b.set_table(table);
  for (uint64_t k : keys) b.add_keys(k);
  for (double v : values) b.add_values(v);
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: request_seeds DIR\n");
    return 2;
  }
  const std::string dir = argv[1];
  std::vector<std::pair<std::string, std::string>> seeds;
  std::string s;
  Add(&s, 1, Batch("q", {0, 1, 63, 1}, {1.0, -2.0, 0.5, 3.0}));
  Add(&s, 1, Batch("f", {7, 7}, {0.5, -0.5}));
  Add(&s, 1, Batch("r", {3, 3, 3}, {1e100, -1e100, 1e99}));
  seeds.emplace_back("batches", s);
  s.clear();
  ccbeta::v1::Table t;
  t.set_name("new");
  t.add_shape(4);
  t.add_shape(2);
  t.mutable_rule()->mutable_ccbeta()->set_k(0.5);
  Add(&s, 0, t);
  Add(&s, 1, Batch("new", {0, 7}, {1.0, 2.0}));
  seeds.emplace_back("create_then_update", s);
  s.clear();
  ccbeta::v1::RestoreRequest restore;
  restore.set_table("q");
  ccbeta::v1::Entry* e = restore.add_entries();
  e->set_key(5);
  e->set_estimate(1.5);
  e->set_beta(0.5);
  e->set_count(3);
  for (int i = 0; i < 3; ++i) e->add_rule_state(0.25);
  Add(&s, 3, restore);
  ccbeta::v1::LookupRequest lookup;
  lookup.set_table("q");
  lookup.add_keys(5);
  Add(&s, 4, lookup);
  seeds.emplace_back("restore_then_lookup", s);
  s.clear();
  Add(&s, 1, Batch("q", {1}, {1.0}));
  s += std::string("\x05\x01q", 3);  // delete "q" (odd length)
  s += std::string("\x05\x02qq", 4);
  seeds.emplace_back("update_then_delete", s);
  for (const auto& [name, bytes] : seeds) {
    std::ofstream(dir + "/" + name, std::ios::binary) << bytes;
  }
  return 0;
}

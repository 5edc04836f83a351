// Every entry of a table through Scan, for bit-for-bit comparisons.

#ifndef CCBETA_TESTS_SUPPORT_SCAN_ALL_H_
#define CCBETA_TESTS_SUPPORT_SCAN_ALL_H_

#include <string>
#include <vector>

#include "client/client.h"
#include "gtest/gtest.h"

namespace ccbeta::testing {

// Every entry of `table`, in key order; a failed Scan is a test failure
// (and gives what was read before it).
inline std::vector<v1::Entry> ScanAll(Client& client, const std::string& table) {
  std::vector<v1::Entry> out;
  const absl::Status scanned = client.Scan(table, 0, 0, [&](const v1::ScanResponse& page) {
    out.insert(out.end(), page.entries().begin(), page.entries().end());
  });
  EXPECT_TRUE(scanned.ok()) << scanned;
  return out;
}

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_SCAN_ALL_H_

// The table spec every test builds.

#ifndef CCBETA_TESTS_SUPPORT_TABLE_SPEC_H_
#define CCBETA_TESTS_SUPPORT_TABLE_SPEC_H_

#include <cstdint>
#include <string>
#include <vector>

#include "ccbeta/v1/ccbeta.pb.h"

namespace ccbeta::testing {

// `name` of `shape`, ccBeta with the server's defaults otherwise.
inline v1::Table Spec(const std::string& name, const std::vector<uint32_t>& shape = {16, 4}) {
  v1::Table t;
  t.set_name(name);
  for (uint32_t d : shape) t.add_shape(d);
  return t;
}

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_TABLE_SPEC_H_

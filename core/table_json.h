// A table as JSON, the one form every program that shows a table writes: the
// web view's API (GET /api/tables/NAME) and the CLI's `--format json`.
//
//   {"name": "q", "shape": [1024, 4], "entries": 4096, "rule": "ccbeta",
//    "rule_text": "ccbeta(k=0.9, ...)", "params": {"k": 0.9, ...},
//    "initial_estimate": 0, "description": "", "total_updates": 0}
//
// plus "damage" for a table that did not load whole. Its own library
// (ccbeta_table_json), so the estimator core links no JSON.

#ifndef CCBETA_CORE_TABLE_JSON_H_
#define CCBETA_CORE_TABLE_JSON_H_

#include "core/registry.h"
#include "nlohmann/json.hpp"

namespace ccbeta {

nlohmann::ordered_json TableJson(const TableInfo& info);

}  // namespace ccbeta

#endif  // CCBETA_CORE_TABLE_JSON_H_

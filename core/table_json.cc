#include "core/table_json.h"

#include <string>

#include "core/step_size_rule.h"

namespace ccbeta {

nlohmann::ordered_json TableJson(const TableInfo& info) {
  nlohmann::ordered_json params = nlohmann::ordered_json::object();
  for (const auto& [name, value] : RuleParams(info.config.rule)) params[name] = value;
  nlohmann::ordered_json j;
  j["name"] = info.config.name;
  j["shape"] = info.config.shape;
  j["entries"] = info.entries;
  j["rule"] = std::string(RuleName(info.config.rule));
  j["rule_text"] = DescribeRule(info.config.rule);
  j["params"] = params;
  j["initial_estimate"] = info.config.initial_estimate;
  j["description"] = info.config.description;
  j["total_updates"] = info.total_updates;
  // A table that did not load whole says why (it refuses updates).
  if (!info.damage.empty()) j["damage"] = info.damage;
  return j;
}

}  // namespace ccbeta

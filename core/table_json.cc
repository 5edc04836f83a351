#include "core/table_json.h"

#include <string>
#include <variant>

#include "core/step_size_rule.h"

namespace ccbeta {

namespace {

// Every rule's parameters by name: the field rules' from RuleParams, and
// the classic rules' own (the API gave {} for ccbeta and fixed tables).
nlohmann::ordered_json ParamsJson(const StepSizeRule& rule) {
  nlohmann::ordered_json params = nlohmann::ordered_json::object();
  if (const auto* cc = std::get_if<CcBetaRule>(&rule)) {
    const CcBetaRule::Params& p = cc->params();
    params["k"] = p.k;
    params["min_beta"] = p.min_beta;
    params["max_beta"] = p.max_beta;
    params["normalisation"] = p.normalisation == CcBetaRule::Normalisation::kSign ? "sign" : "raw";
    params["weighting"] = p.weighting == CcBetaRule::Weighting::kCc ? "cc" : "cc2";
  } else if (const auto* fixed = std::get_if<FixedRule>(&rule)) {
    params["beta"] = fixed->beta();
  }  // reducing: beta = 1/i, nothing to set
  for (const auto& [name, value] : RuleParams(rule)) params[name] = value;
  return params;
}

}  // namespace

nlohmann::ordered_json TableJson(const TableInfo& info) {
  const nlohmann::ordered_json params = ParamsJson(info.config.rule);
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

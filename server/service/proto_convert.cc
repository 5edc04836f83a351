#include "server/service/proto_convert.h"

#include "absl/strings/str_cat.h"
#include "google/protobuf/descriptor.h"
#include "google/protobuf/message.h"

namespace ccbeta::service {
namespace {

namespace pb = google::protobuf;

// The rules whose parameters are ParamSpecs travel as a message of optional
// doubles named as the parameters, in the Rule oneof field of the rule's
// name (tests/service/proto_convert_test.cc pins the two lists alike).
absl::StatusOr<StepSizeRule> ParamRuleFromProto(const v1::Rule& rule) {
  const pb::Reflection* reflection = rule.GetReflection();
  const pb::FieldDescriptor* kind =
      reflection->GetOneofFieldDescriptor(rule, v1::Rule::descriptor()->oneof_decl(0));
  const pb::Message& message = reflection->GetMessage(rule, kind);
  std::vector<const pb::FieldDescriptor*> set;
  message.GetReflection()->ListFields(message, &set);
  NamedParams params;
  for (const pb::FieldDescriptor* field : set) {
    params.emplace_back(field->name(), message.GetReflection()->GetDouble(message, field));
  }
  return MakeParamRule(kind->name(), params);
}

void ParamRuleToProto(const StepSizeRule& rule, v1::Rule* out) {
  const pb::FieldDescriptor* kind = v1::Rule::descriptor()->FindFieldByName(
      std::string(RuleName(rule)));
  pb::Message* message = out->GetReflection()->MutableMessage(out, kind);
  const pb::Descriptor* descriptor = message->GetDescriptor();
  for (const auto& [name, value] : RuleParams(rule)) {
    message->GetReflection()->SetDouble(message, descriptor->FindFieldByName(name), value);
  }
}

}  // namespace

absl::StatusOr<StepSizeRule> RuleFromProto(const v1::Rule& rule) {
  // A rule this ccbetad does not know (from a newer client) arrives as an
  // unknown field with the oneof unset: it must not turn into the default.
  if (!rule.GetReflection()->GetUnknownFields(rule).empty()) {
    return absl::InvalidArgumentError(
        "the rule is of a kind this ccbetad does not know (is the server older than the client?)");
  }
  switch (rule.kind_case()) {
    case v1::Rule::KIND_NOT_SET:
      return StepSizeRule(*CcBetaRule::Create({}));
    case v1::Rule::kCcbeta: {
      const v1::CcBetaRule& r = rule.ccbeta();
      CcBetaRule::Params p;
      if (r.has_k()) p.k = r.k();
      if (r.has_min_beta()) p.min_beta = r.min_beta();
      if (r.has_max_beta()) p.max_beta = r.max_beta();
      switch (r.normalisation()) {
        case v1::NORMALISATION_SIGN:
          p.normalisation = CcBetaRule::Normalisation::kSign;
          break;
        case v1::NORMALISATION_RAW:
          p.normalisation = CcBetaRule::Normalisation::kRaw;
          break;
        default:
          return absl::InvalidArgumentError(
              absl::StrCat("ccbeta: unknown normalisation ", r.normalisation()));
      }
      switch (r.weighting()) {
        case v1::WEIGHTING_CC:
          p.weighting = CcBetaRule::Weighting::kCc;
          break;
        case v1::WEIGHTING_CC2:
          p.weighting = CcBetaRule::Weighting::kCc2;
          break;
        default:
          return absl::InvalidArgumentError(
              absl::StrCat("ccbeta: unknown weighting ", r.weighting()));
      }
      absl::StatusOr<CcBetaRule> made = CcBetaRule::Create(p);
      if (!made.ok()) return made.status();
      return StepSizeRule(*made);
    }
    case v1::Rule::kFixed: {
      absl::StatusOr<FixedRule> made = FixedRule::Create(rule.fixed().beta());
      if (!made.ok()) return made.status();
      return StepSizeRule(*made);
    }
    case v1::Rule::kReducing:
      return StepSizeRule(*ReducingRule::Create());
    default:
      return ParamRuleFromProto(rule);
  }
}

void RuleToProto(const StepSizeRule& rule, v1::Rule* out) {
  if (const auto* cc = std::get_if<CcBetaRule>(&rule)) {
    const CcBetaRule::Params& p = cc->params();
    v1::CcBetaRule* r = out->mutable_ccbeta();
    r->set_k(p.k);
    r->set_min_beta(p.min_beta);
    r->set_max_beta(p.max_beta);
    r->set_normalisation(p.normalisation == CcBetaRule::Normalisation::kSign
                             ? v1::NORMALISATION_SIGN
                             : v1::NORMALISATION_RAW);
    r->set_weighting(p.weighting == CcBetaRule::Weighting::kCc ? v1::WEIGHTING_CC
                                                                : v1::WEIGHTING_CC2);
  } else if (const auto* fixed = std::get_if<FixedRule>(&rule)) {
    out->mutable_fixed()->set_beta(fixed->beta());
  } else if (std::holds_alternative<ReducingRule>(rule)) {
    out->mutable_reducing();
  } else {
    ParamRuleToProto(rule, out);
  }
}

absl::StatusOr<TableConfig> ConfigFromProto(const v1::Table& table) {
  TableConfig config;
  config.name = table.name();
  config.shape.assign(table.shape().begin(), table.shape().end());
  absl::StatusOr<StepSizeRule> rule = RuleFromProto(table.rule());
  if (!rule.ok()) return rule.status();
  config.rule = *rule;
  config.initial_estimate = table.initial_estimate();
  config.description = table.description();
  return config;
}

void TableToProto(const TableInfo& info, v1::Table* out) {
  out->set_name(info.config.name);
  for (uint32_t d : info.config.shape) out->add_shape(d);
  RuleToProto(info.config.rule, out->mutable_rule());
  out->set_initial_estimate(info.config.initial_estimate);
  out->set_description(info.config.description);
  out->set_entries(info.entries);
  out->set_total_updates(info.total_updates);
  out->set_damage(info.damage);
}

void EntryToProto(uint64_t key, const EntryState& state, v1::Entry* out) {
  out->set_key(key);
  out->set_estimate(state.estimate);
  out->set_beta(state.beta);
  out->set_cc(state.cc);
  out->set_count(state.count);
  out->set_variance(state.variance);
  for (double v : state.rule_state) out->add_rule_state(v);
}

absl::StatusOr<std::pair<uint64_t, EntryState>> EntryFromProto(const v1::Entry& entry) {
  if (entry.rule_state_size() != 3) {
    return absl::InvalidArgumentError(absl::StrCat("entry for key ", entry.key(), " has ",
                                                   entry.rule_state_size(),
                                                   " rule_state values; 3 are needed"));
  }
  EntryState state;
  state.estimate = entry.estimate();
  state.beta = entry.beta();
  state.cc = entry.cc();
  state.count = entry.count();
  state.variance = entry.variance();
  for (int i = 0; i < 3; ++i) state.rule_state[i] = entry.rule_state(i);
  return std::make_pair(entry.key(), state);
}

}  // namespace ccbeta::service

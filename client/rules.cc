#include "client/rules.h"

#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "google/protobuf/descriptor.h"
#include "google/protobuf/message.h"

namespace ccbeta {
namespace {

namespace pb = google::protobuf;

const pb::OneofDescriptor& Kinds() { return *v1::Rule::descriptor()->oneof_decl(0); }

const pb::FieldDescriptor* KindField(absl::string_view kind) {
  const pb::FieldDescriptor* f = v1::Rule::descriptor()->FindFieldByName(std::string(kind));
  return f != nullptr && f->containing_oneof() == &Kinds() ? f : nullptr;
}

std::vector<std::string> DoubleFields(const pb::Descriptor& message) {
  std::vector<std::string> names;
  for (int i = 0; i < message.field_count(); ++i) {
    if (message.field(i)->type() == pb::FieldDescriptor::TYPE_DOUBLE) {
      names.push_back(message.field(i)->name());
    }
  }
  return names;
}

}  // namespace

std::vector<std::string> WireRuleKinds() {
  std::vector<std::string> kinds;
  for (int i = 0; i < Kinds().field_count(); ++i) kinds.push_back(Kinds().field(i)->name());
  return kinds;
}

std::vector<std::string> WireRuleParams(absl::string_view kind) {
  const pb::FieldDescriptor* f = KindField(kind);
  return f == nullptr ? std::vector<std::string>{} : DoubleFields(*f->message_type());
}

absl::StatusOr<v1::Rule> MakeWireRule(absl::string_view kind,
                                      const std::vector<std::string>& params) {
  const pb::FieldDescriptor* f = KindField(kind);
  if (f == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat("unknown rule \"", kind, "\"; the rules are ",
                                                   absl::StrJoin(WireRuleKinds(), ", ")));
  }
  v1::Rule rule;
  pb::Message* message = rule.GetReflection()->MutableMessage(&rule, f);
  const pb::Reflection* reflection = message->GetReflection();
  for (const std::string& param : params) {
    std::pair<std::string, std::string> kv = absl::StrSplit(param, absl::MaxSplits('=', 1));
    const pb::FieldDescriptor* p = message->GetDescriptor()->FindFieldByName(kv.first);
    if (p == nullptr || p->type() != pb::FieldDescriptor::TYPE_DOUBLE) {
      const std::vector<std::string> names = WireRuleParams(kind);
      return absl::InvalidArgumentError(absl::StrCat(
          kind, " has no parameter \"", kv.first, "\"",
          names.empty() ? "; it has none" : absl::StrCat("; it has ", absl::StrJoin(names, ", "))));
    }
    double value = 0;
    if (!absl::SimpleAtod(kv.second, &value)) {
      return absl::InvalidArgumentError(
          absl::StrCat(kind, ": ", kv.first, " must be a number, got \"", kv.second, "\""));
    }
    if (reflection->HasField(*message, p)) {
      return absl::InvalidArgumentError(absl::StrCat(kind, ": ", kv.first, " given twice"));
    }
    reflection->SetDouble(message, p, value);
  }
  return rule;
}

std::string RuleText(const v1::Rule& rule) {
  switch (rule.kind_case()) {
    case v1::Rule::KIND_NOT_SET:
      return "ccbeta";
    case v1::Rule::kCcbeta: {
      const v1::CcBetaRule& r = rule.ccbeta();
      return absl::StrFormat("ccbeta(k=%g, min_beta=%g, max_beta=%g, %s, %s)", r.k(),
                             r.min_beta(), r.max_beta(),
                             r.normalisation() == v1::NORMALISATION_RAW ? "raw" : "sign",
                             r.weighting() == v1::WEIGHTING_CC2 ? "cc2" : "cc");
    }
    case v1::Rule::kReducing:
      return "reducing(1/i)";
    default:
      break;
  }
  const pb::FieldDescriptor* f = rule.GetReflection()->GetOneofFieldDescriptor(rule, &Kinds());
  const pb::Message& message = rule.GetReflection()->GetMessage(rule, f);
  std::vector<const pb::FieldDescriptor*> set;
  message.GetReflection()->ListFields(message, &set);
  std::vector<std::string> parts;
  for (const pb::FieldDescriptor* p : set) {
    parts.push_back(
        absl::StrFormat("%s=%g", p->name(), message.GetReflection()->GetDouble(message, p)));
  }
  return absl::StrCat(f->name(), "(", absl::StrJoin(parts, ", "), ")");
}

}  // namespace ccbeta

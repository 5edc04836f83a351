// The wire form of every rule: the proto's messages and the core's ParamSpecs
// name the same parameters, and each rule crosses both ways unchanged.

#include "server/service/proto_convert.h"

#include <string>

#include "google/protobuf/descriptor.h"
#include "gtest/gtest.h"

namespace ccbeta::service {
namespace {

namespace pb = google::protobuf;

TEST(ProtoConvertTest, EveryParamRuleHasItsMessageFieldForField) {
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    const pb::FieldDescriptor* field =
        v1::Rule::descriptor()->FindFieldByName(std::string(kind.name));
    ASSERT_NE(field, nullptr) << "no Rule." << kind.name;
    ASSERT_EQ(field->containing_oneof(), v1::Rule::descriptor()->oneof_decl(0)) << kind.name;
    const pb::Descriptor* message = field->message_type();
    ASSERT_EQ(message->field_count(), static_cast<int>(kind.params.size())) << kind.name;
    for (size_t i = 0; i < kind.params.size(); ++i) {
      const pb::FieldDescriptor* p = message->field(static_cast<int>(i));
      EXPECT_EQ(p->name(), kind.params[i].name) << kind.name;
      EXPECT_EQ(p->number(), static_cast<int>(i) + 1) << kind.name;
      EXPECT_EQ(p->type(), pb::FieldDescriptor::TYPE_DOUBLE) << kind.name << "." << p->name();
      EXPECT_TRUE(p->has_presence()) << kind.name << "." << p->name() << " must be optional";
    }
  }
  // And every oneof field is a rule the core knows: the three classic ones
  // and the parameter rules.
  EXPECT_EQ(v1::Rule::descriptor()->oneof_decl(0)->field_count(),
            3 + static_cast<int>(ParamRuleKinds().size()));
}

TEST(ProtoConvertTest, UnsetParametersTakeDefaultsAndRoundTrip) {
  v1::Rule wire;
  wire.mutable_idbd()->set_theta(0.02);
  absl::StatusOr<StepSizeRule> rule = RuleFromProto(wire);
  ASSERT_TRUE(rule.ok()) << rule.status();
  EXPECT_EQ(DescribeRule(*rule), "idbd(theta=0.02, initial_beta=0.05, min_beta=1e-06, max_beta=1)");
  v1::Rule back;
  RuleToProto(*rule, &back);
  EXPECT_TRUE(back.idbd().has_min_beta());  // responses carry every parameter
  EXPECT_EQ(back.idbd().initial_beta(), 0.05);
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    absl::StatusOr<StepSizeRule> made = MakeParamRule(kind.name, {});
    ASSERT_TRUE(made.ok());
    v1::Rule out;
    RuleToProto(*made, &out);
    absl::StatusOr<StepSizeRule> again = RuleFromProto(out);
    ASSERT_TRUE(again.ok()) << kind.name << ": " << again.status();
    EXPECT_TRUE(SameRule(*made, *again)) << kind.name;
  }
}

TEST(ProtoConvertTest, BadParameterIsInvalidArgumentNamingIt) {
  v1::Rule wire;
  wire.mutable_ccpersist()->set_nu_fast(1.5);
  absl::StatusOr<StepSizeRule> rule = RuleFromProto(wire);
  EXPECT_EQ(rule.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(rule.status().message(), "ccpersist: nu_fast must be in (0, 1], got 1.5");
}

TEST(ProtoConvertTest, RuleOfAnUnknownKindIsRefusedNotDefaulted) {
  // A newer client's rule kind 99 with one double parameter: field 99,
  // length-delimited, holding field 1 as a fixed64.
  std::string bytes = "\x9a\x06\x09\x09" + std::string(8, '\0');
  v1::Rule wire;
  ASSERT_TRUE(wire.ParseFromString(bytes));
  EXPECT_EQ(wire.kind_case(), v1::Rule::KIND_NOT_SET);
  absl::StatusOr<StepSizeRule> rule = RuleFromProto(wire);
  EXPECT_EQ(rule.status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ccbeta::service

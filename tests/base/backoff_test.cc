#include "base/backoff.h"

#include "gtest/gtest.h"

namespace ccbeta {
namespace {

TEST(BackoffTest, DoublesUpToItsMaximumAndResets) {
  Backoff b(absl::Milliseconds(100), absl::Milliseconds(500));
  EXPECT_EQ(b.current(), absl::Milliseconds(100));
  EXPECT_EQ(b.Next(), absl::Milliseconds(100));
  EXPECT_EQ(b.Next(), absl::Milliseconds(200));
  EXPECT_EQ(b.current(), absl::Milliseconds(400));  // looks, does not move on
  EXPECT_EQ(b.Next(), absl::Milliseconds(400));
  EXPECT_EQ(b.Next(), absl::Milliseconds(500));
  EXPECT_EQ(b.Next(), absl::Milliseconds(500));
  b.Reset();
  EXPECT_EQ(b.Next(), absl::Milliseconds(100));
}

TEST(BackoffTest, AMaximumBelowTheStartIsTheStart) {
  Backoff b(absl::Seconds(1), absl::Milliseconds(10));
  EXPECT_EQ(b.Next(), absl::Seconds(1));
  EXPECT_EQ(b.Next(), absl::Seconds(1));
}

}  // namespace
}  // namespace ccbeta

// The bench's key generators: streams of different seeds must send keys of
// their own. Seeded at seed * splitmix64's step, each seed's keys were the
// previous seed's one key later, so 16 durable streams updated the same
// entries and a commit coalesced them to a sixteenth (issue 20's 16-stream
// figures measured that).

#include "bench/workload.h"

#include <set>
#include <utility>

#include "gtest/gtest.h"

namespace ccbeta::bench {
namespace {

TEST(KeyGenTest, StreamsOfDifferentSeedsShareAlmostNoKeys) {
  Workload w;
  w.entries = uint64_t{1} << 32;
  constexpr int kStreams = 16, kKeys = 4096;
  std::set<uint64_t> seen;
  int shared = 0;
  for (int stream = 0; stream < kStreams; ++stream) {
    KeyGen keys(w, 5 + stream);  // the durable streams' seeds
    for (int i = 0; i < kKeys; ++i) shared += seen.insert(keys.Next()).second ? 0 : 1;
  }
  // 65,536 uniform draws from 2^32 keys: about half a repeat expected.
  EXPECT_LT(shared, 10);
}

TEST(KeyGenTest, ASeedGivesTheSameKeysEachTime) {
  Workload w;
  w.entries = 1000;
  KeyGen a(w, 11), b(w, 11);
  for (int i = 0; i < 100; ++i) {
    const uint64_t k = a.Next();
    EXPECT_EQ(k, b.Next());
    EXPECT_LT(k, w.entries);
  }
}

TEST(KeyGenTest, SkewedKeysFavourTheLowEnd) {
  Workload w;
  w.entries = 1 << 20;
  w.skewed = true;
  KeyGen keys(w, 3);
  int low = 0;
  for (int i = 0; i < 10000; ++i) low += keys.Next() < w.entries / 16 ? 1 : 0;
  // key = entries * u^4: P(key < entries/16) = P(u < 1/2) = 1/2.
  EXPECT_NEAR(low, 5000, 300);
}

}  // namespace
}  // namespace ccbeta::bench

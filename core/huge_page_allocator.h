// `HugePageAllocator` backs large arrays (a table's entries) with
// transparent huge pages where the kernel offers them.
//
// A 16M-entry table is 1 GiB. In 4 KiB pages, that is 262,144 page faults
// to fill it (seconds on a virtual machine) and a TLB miss on nearly every
// random update. Allocations of at least 2 MiB are therefore mapped
// directly, aligned to 2 MiB, and marked `MADV_HUGEPAGE`, which Debian's
// default THP setting ("madvise") honours; where it does not, they are
// ordinary pages and nothing else changes. Smaller allocations use
// `std::allocator`. Freed large arrays go straight back to the system.

#ifndef CCBETA_CORE_HUGE_PAGE_ALLOCATOR_H_
#define CCBETA_CORE_HUGE_PAGE_ALLOCATOR_H_

#include <sys/mman.h>

#include <cstddef>
#include <cstdint>
#include <memory>
#include <new>

namespace ccbeta {

inline constexpr size_t kHugePageBytes = size_t{2} << 20;

// Maps `bytes` (a multiple of kHugePageBytes) aligned to kHugePageBytes;
// nullptr when the system has no memory for it.
inline void* MapHugePages(size_t bytes) {
  // Map one huge page more than needed and cut the unaligned ends off.
  const size_t padded = bytes + kHugePageBytes;
  void* raw = mmap(nullptr, padded, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (raw == MAP_FAILED) return nullptr;
  const uintptr_t start = reinterpret_cast<uintptr_t>(raw);
  const uintptr_t aligned = (start + kHugePageBytes - 1) & ~(uintptr_t{kHugePageBytes} - 1);
  if (aligned > start) munmap(raw, aligned - start);
  const uintptr_t end = start + padded;
  if (end > aligned + bytes) munmap(reinterpret_cast<void*>(aligned + bytes), end - aligned - bytes);
  void* p = reinterpret_cast<void*>(aligned);
#ifdef MADV_HUGEPAGE
  madvise(p, bytes, MADV_HUGEPAGE);  // advice: failure leaves ordinary pages
#endif
  return p;
}

template <typename T>
class HugePageAllocator {
 public:
  using value_type = T;

  HugePageAllocator() = default;
  template <typename U>
  HugePageAllocator(const HugePageAllocator<U>&) {}  // NOLINT: allocators convert implicitly

  T* allocate(size_t n) {
    if (n > SIZE_MAX / sizeof(T)) throw std::bad_alloc();
    const size_t bytes = n * sizeof(T);
    if (bytes < kHugePageBytes) return std::allocator<T>().allocate(n);
    void* p = MapHugePages(Rounded(bytes));
    if (p == nullptr) throw std::bad_alloc();
    return static_cast<T*>(p);
  }

  void deallocate(T* p, size_t n) {
    const size_t bytes = n * sizeof(T);
    if (bytes < kHugePageBytes) {
      std::allocator<T>().deallocate(p, n);
    } else {
      munmap(p, Rounded(bytes));
    }
  }

  friend bool operator==(const HugePageAllocator&, const HugePageAllocator&) { return true; }
  friend bool operator!=(const HugePageAllocator&, const HugePageAllocator&) { return false; }

 private:
  static size_t Rounded(size_t bytes) {
    return (bytes + kHugePageBytes - 1) & ~(kHugePageBytes - 1);
  }
};

}  // namespace ccbeta

#endif  // CCBETA_CORE_HUGE_PAGE_ALLOCATOR_H_

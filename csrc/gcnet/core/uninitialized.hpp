#pragma once
// A std::vector whose resize(n) leaves trivial elements unwritten. Kernels that overwrite a
// fresh buffer anyway would otherwise pay a memset of it (and, for buffers of a few hundred
// KB, the page faults of touching it twice).

#include <memory>
#include <new>
#include <type_traits>
#include <utility>
#include <vector>

namespace gcnet {

template <class T>
struct NoInitAllocator : std::allocator<T> {
  template <class U>
  struct rebind {
    using other = NoInitAllocator<U>;
  };
  NoInitAllocator() = default;
  template <class U>
  NoInitAllocator(const NoInitAllocator<U>&) noexcept {}

  template <class U>
  void construct(U* p) noexcept(std::is_nothrow_default_constructible<U>::value) {
    ::new (static_cast<void*>(p)) U;  // default-initialisation: no zeroing for trivial types
  }
  template <class U, class... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};

template <class T>
using UninitVector = std::vector<T, NoInitAllocator<T>>;

}  // namespace gcnet

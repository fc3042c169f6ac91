// A non-owning reference to a callable, like C++26's std::function_ref: two pointers, copied freely, never
// allocates (std::function heap-allocates any lambda that captures more than two pointers, which a per-matmul
// parallel_for must not do). The callable must outlive the reference: take FunctionRef as a parameter, not as
// a member that outlives the call.
#pragma once
#include <memory>
#include <type_traits>
#include <utility>

namespace tp {

template <class Signature>
class FunctionRef;

template <class R, class... Args>
class FunctionRef<R(Args...)> {
public:
    template <class F, class = std::enable_if_t<!std::is_same_v<std::decay_t<F>, FunctionRef>>>
    FunctionRef(F&& f) noexcept  // NOLINT: implicit on purpose, pass a lambda
        : obj_(const_cast<void*>(static_cast<const void*>(std::addressof(f)))),
          call_([](void* o, Args... args) -> R {
              return (*static_cast<std::remove_reference_t<F>*>(o))(std::forward<Args>(args)...);
          }) {}
    R operator()(Args... args) const { return call_(obj_, std::forward<Args>(args)...); }

private:
    void* obj_;
    R (*call_)(void*, Args...);
};

}  // namespace tp

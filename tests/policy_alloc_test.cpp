// Pins runtime/policy.h's allocation contract: once a PolicyState has run a step, another step with the same
// image size, instruction and (default) sampler makes no heap allocation, on any thread. The test binary
// interposes glibc's allocation entry points (malloc, calloc, realloc, aligned_alloc, posix_memalign, memalign;
// operator new goes through malloc) and counts calls while a step runs; under AddressSanitizer (make test-sanitize),
// which owns those entry points, its allocator hooks count them instead.
// THINKPROPRIO_ALLOC_TRACE=1 prints a backtrace of each counted allocation (to find a new one).
#include <execinfo.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <cstring>

#include <gtest/gtest.h>

#include "runtime/model.h"
#include "runtime/policy.h"
#include "tests/tiny_fixture.h"


namespace {
std::atomic<bool> g_counting{false};
std::atomic<long> g_allocations{0};
bool g_trace = false;

void count() {
    if (!g_counting.load(std::memory_order_relaxed)) return;
    g_allocations.fetch_add(1, std::memory_order_relaxed);
    if (g_trace) {
        g_counting.store(false);  // backtrace() must not recurse into the count
        void* frames[24];
        const int n = backtrace(frames, 24);
        const char line[] = "---- allocation during a steady-state step:\n";
        (void)!write(2, line, sizeof line - 1);
        backtrace_symbols_fd(frames, n, 2);
        g_counting.store(true);
    }
}
}  // namespace

#if defined(__SANITIZE_ADDRESS__)
// make test-sanitize: ASan replaces malloc and friends itself, so a second definition here cannot coexist with it
// (the binary crashed at start-up); its allocator calls these hooks for every allocation instead (operator new
// included), so the same contract is counted under the sanitizers too.
extern "C" {
void __sanitizer_install_malloc_and_free_hooks(void (*malloc_hook)(const volatile void*, size_t),
                                               void (*free_hook)(const volatile void*));
}
namespace {
void on_malloc(const volatile void*, size_t) { count(); }
void on_free(const volatile void*) {}
const bool g_hooks_installed = (__sanitizer_install_malloc_and_free_hooks(on_malloc, on_free), true);
}  // namespace
#else
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
}
extern "C" {
void* malloc(size_t n) {
    count();
    return __libc_malloc(n);
}
void* calloc(size_t a, size_t b) {
    count();
    return __libc_calloc(a, b);
}
void* realloc(void* p, size_t n) {
    count();
    return __libc_realloc(p, n);
}
void* aligned_alloc(size_t align, size_t n) {
    count();
    return __libc_memalign(align, n);
}
void* memalign(size_t align, size_t n) {
    count();
    return __libc_memalign(align, n);
}
int posix_memalign(void** out, size_t align, size_t n) {
    count();
    void* p = __libc_memalign(align, n);
    if (!p) return ENOMEM;
    *out = p;
    return 0;
}
}
#endif

namespace {

long allocations_in(const std::function<void()>& fn) {
    g_allocations = 0;
    g_counting = true;
    fn();
    g_counting = false;
    return g_allocations.load();
}

TEST(PolicyAlloc, TheCounterSeesAllocations) {
    // the test cannot pass by counting nothing
    // (each pointer escapes through a volatile store: an allocation whose result is unused may be removed by the
    // compiler, as GCC -O3 does for the aligned_alloc / free pair in the sanitizer build)
    static void* volatile sink;
    EXPECT_GE(allocations_in([] {
                  std::vector<float>* v = new std::vector<float>(1000);
                  sink = v->data();
                  delete v;
                  void* p = std::aligned_alloc(64, 4096);
                  sink = p;
                  std::free(p);
              }),
              3);
}

TEST(PolicyAlloc, SteadyStateStepAllocatesNothing) {
    g_trace = std::getenv("THINKPROPRIO_ALLOC_TRACE") != nullptr;
    if (g_trace) {
        void* warm[2];
        backtrace(warm, 2);  // loads libgcc before counting starts
    }
    auto model = tp::Model::load(tp_test::tiny_models().gguf);
    for (int threads : {1, 2}) {
        tp_test::Inputs in = tp_test::make_inputs(224, 31);
        tp::PolicyState st(*model, threads);
        tp::PolicyOptions opt;
        tp::PolicyResult r;
        tp::policy_predict(*model, st, in.obs, opt, r);  // sizes every buffer
        tp::policy_predict(*model, st, in.obs, opt, r);
        const std::vector<float> first = r.actions;
        in.obs.seed += 1;  // new noise, same shapes
        in.obs.proprio[0] += 0.01;
        const long n = allocations_in([&] { tp::policy_predict(*model, st, in.obs, opt, r); });
        EXPECT_EQ(n, 0) << threads << " thread(s): heap allocations in a steady-state step (run with "
                        << "THINKPROPRIO_ALLOC_TRACE=1 to see where)";
        EXPECT_NE(r.actions, first) << "the counted step really ran";
        EXPECT_EQ(r.sampler_stats.nfe, 4);
    }
}

}  // namespace

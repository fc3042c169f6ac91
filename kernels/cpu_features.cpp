// CPU feature detection (cpuid + xgetbv) and the process-wide ISA choice.
//
// A feature counts only when both the CPU reports it and the OS saves the register state it needs: AVX/AVX2/FMA/F16C
// need XCR0 bits 1-2 (SSE + YMM state), AVX-512 additionally bits 5-7 (opmask, ZMM_Hi256, Hi16_ZMM).
//
// Isa::AVX512 needs avx512f/bw/vl/dq plus fma/f16c/avx2; AVX512_VNNI adds avx512vnni; AVX512_BF16 adds
// avx512bf16 on top of that (every CPU with AVX512_BF16 also has VNNI). Each level's kernel file is compiled with
// exactly its level's flags (CMakeLists.txt, TP_ISA_FLAGS_<suffix>), so no file can emit an instruction its level does not check.
#include <atomic>
#include <cstdlib>
#include <cstring>
#include <string>

#include "base/error.h"
#include "kernels/kernels.h"

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#define TP_X86 1
#endif

namespace tp {

namespace {

#ifdef TP_X86
bool cpuid(unsigned leaf, unsigned subleaf, unsigned r[4]) {
    unsigned max_leaf = __get_cpuid_max(leaf & 0x80000000u, nullptr);
    if (max_leaf < leaf) {
        r[0] = r[1] = r[2] = r[3] = 0;
        return false;
    }
    __cpuid_count(leaf, subleaf, r[0], r[1], r[2], r[3]);
    return true;
}

uint64_t xgetbv0() {
    uint32_t eax = 0, edx = 0;
    // xgetbv with ecx = 0 (XCR0). Encoded as bytes so no -mxsave is needed; only executed when OSXSAVE is set.
    __asm__ volatile(".byte 0x0f, 0x01, 0xd0" : "=a"(eax), "=d"(edx) : "c"(0));
    return (uint64_t(edx) << 32) | eax;
}
#endif

CpuFeatures detect() {
    CpuFeatures f;
#ifdef TP_X86
    unsigned r1[4], r7[4], r71[4];
    if (!cpuid(1, 0, r1)) return f;
    const unsigned ecx1 = r1[2];
    f.sse42 = (ecx1 >> 20) & 1;
    const bool osxsave = (ecx1 >> 27) & 1;
    const bool cpu_avx = (ecx1 >> 28) & 1;
    uint64_t xcr0 = osxsave ? xgetbv0() : 0;
    const bool os_avx = (xcr0 & 0x6) == 0x6;
    const bool os_avx512 = os_avx && (xcr0 & 0xe0) == 0xe0;
    f.avx = cpu_avx && os_avx;
    f.fma = f.avx && ((ecx1 >> 12) & 1);
    f.f16c = f.avx && ((ecx1 >> 29) & 1);
    if (cpuid(7, 0, r7)) {
        const unsigned ebx7 = r7[1], ecx7 = r7[2];
        f.avx2 = f.avx && ((ebx7 >> 5) & 1);
        f.avx512f = os_avx512 && ((ebx7 >> 16) & 1);
        f.avx512dq = f.avx512f && ((ebx7 >> 17) & 1);
        f.avx512bw = f.avx512f && ((ebx7 >> 30) & 1);
        f.avx512vl = f.avx512f && ((ebx7 >> 31) & 1);
        f.avx512vnni = f.avx512f && ((ecx7 >> 11) & 1);
        if (r7[0] >= 1 && cpuid(7, 1, r71)) f.avx512bf16 = f.avx512f && ((r71[0] >> 5) & 1);
    }
#endif
    return f;
}

bool cpu_supports_impl(Isa isa) {
    const CpuFeatures& f = cpu_features();
    switch (isa) {
        case Isa::Scalar: return true;
        case Isa::AVX2: return f.avx && f.avx2 && f.fma && f.f16c;
        case Isa::AVX512:
            return f.avx && f.avx2 && f.fma && f.f16c && f.avx512f && f.avx512bw && f.avx512vl && f.avx512dq;
        case Isa::AVX512_VNNI: return cpu_supports_impl(Isa::AVX512) && f.avx512vnni;
        case Isa::AVX512_BF16: return cpu_supports_impl(Isa::AVX512_VNNI) && f.avx512bf16;
    }
    return false;
}

Isa best_supported() {
    for (int i = kIsaCount - 1; i > 0; --i)
        if (cpu_supports_impl(Isa(i))) return Isa(i);
    return Isa::Scalar;
}

std::string lower(const char* s) {
    std::string r(s);
    for (char& c : r) c = (c >= 'A' && c <= 'Z') ? char(c - 'A' + 'a') : c;
    return r;
}

std::atomic<int> g_active{-1};

}  // namespace

std::string CpuFeatures::describe() const {
    std::string s;
    auto add = [&](bool on, const char* name) {
        if (!on) return;
        if (!s.empty()) s += ' ';
        s += name;
    };
    add(sse42, "sse4.2");
    add(avx, "avx");
    add(avx2, "avx2");
    add(fma, "fma");
    add(f16c, "f16c");
    add(avx512f, "avx512f");
    add(avx512bw, "avx512bw");
    add(avx512vl, "avx512vl");
    add(avx512dq, "avx512dq");
    add(avx512vnni, "avx512vnni");
    add(avx512bf16, "avx512bf16");
    if (s.empty()) s = "baseline";
    return s;
}

const CpuFeatures& cpu_features() {
    static const CpuFeatures f = detect();
    return f;
}

const char* isa_name(Isa isa) {
    switch (isa) {
        case Isa::Scalar: return "scalar";
        case Isa::AVX2: return "avx2";
        case Isa::AVX512: return "avx512";
        case Isa::AVX512_VNNI: return "avx512vnni";
        case Isa::AVX512_BF16: return "avx512bf16";
    }
    return "unknown";
}

Isa best_isa() {
    const Isa hw = best_supported();
    const char* env = std::getenv("THINKPROPRIO_ISA");
    if (!env || !*env) return hw;
    const std::string v = lower(env);
    Isa want;
    if (v == "auto" || v == "best") return hw;
    if (v == "scalar" || v == "generic" || v == "none") want = Isa::Scalar;
    else if (v == "avx2") want = Isa::AVX2;
    else if (v == "avx512") want = Isa::AVX512;
    else if (v == "avx512vnni") want = Isa::AVX512_VNNI;
    else if (v == "avx512bf16") want = Isa::AVX512_BF16;
    else fail("THINKPROPRIO_ISA=", env, ": expected one of scalar, avx2, avx512, avx512vnni, avx512bf16, auto");
    return int(want) < int(hw) ? want : hw;  // capped at what this CPU (and OS) supports
}

bool isa_supported(Isa isa) { return cpu_supports_impl(isa); }

Isa active_isa() {
    int v = g_active.load(std::memory_order_acquire);
    if (v >= 0) return Isa(v);
    const Isa b = best_isa();
    int expected = -1;
    g_active.compare_exchange_strong(expected, int(b), std::memory_order_acq_rel);
    return Isa(g_active.load(std::memory_order_acquire));
}

void set_active_isa(Isa isa) {
    if (int(isa) < 0 || int(isa) >= kIsaCount) fail("set_active_isa: unknown ISA id ", int(isa));
    if (!isa_supported(isa))
        fail("set_active_isa(", isa_name(isa), "): this CPU lacks it (features: ", cpu_features().describe(), ")");
    g_active.store(int(isa), std::memory_order_release);
}

}  // namespace tp

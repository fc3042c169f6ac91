// Micro-kernels of the fused selector (runtime/selector.cpp): the three products of its f32 fast path, one table per
// ISA (kernels/selector_kernels.cpp: scalar; selector_avx2.cpp; selector_avx512.cpp), chosen with active_isa().
//
// The selector certifies each f32 vote with a rigorous error bound (docs/selector-bound.md), so every kernel states
// its summation structure as a "depth": the largest number of roundings any single product term can pass through on
// its way into a result (the n of the classical gamma_n = n u / (1 - n u) bound, including the product's own rounding
// where no FMA is used). A kernel's depth function must stay true to its code; tests/selector_test.cpp checks the
// bound it feeds against measured errors on every ISA.
//
// Like kernels/matmul_internal.h, this header stays free of inline functions and templates (the ISA files include
// it, and a copy compiled with AVX-512 enabled could become the program's only one).
#pragma once
#include <cstdint>

#include "kernels/kernels.h"

namespace tp {

struct SelectorKernels {
    const char* name;
    // out[r * ldo + k] = sum_d a[r * D + d] * b[k * D + d] in double, for r < na, k < nb (the branches' logits).
    void (*dot_f64)(const double* a, int64_t na, const double* b, int64_t nb, int64_t D, double* out, int64_t ldo);
    // q[r * D + d] = sum_k e[r * n + k] * g[k * D + d] in f32, for r < ne, d < D (the vote scores: softmax weights
    // times the rows of P, D = N_v). Each element's arithmetic depends only on its weights row and g (never on r or ne).
    void (*weighted_sum_f32)(const float* e, int64_t ne, const float* g, int64_t n, int64_t D, float* q);
    // s[r * lds + j] = sum_d q[r * D + d] * h[j * D + d] in f32, for r < nq, j < nh (the guide-visual products
    // P = G' H^T).
    // Each element's arithmetic depends only on its two rows (never on r, j, nq or nh).
    void (*scores_f32)(const float* q, int64_t nq, const float* h, int64_t nh, int64_t D, float* s, int64_t lds);
    int64_t (*scores_depth)(int64_t D);        // depth of scores_f32 for rows of length D
    int64_t (*weighted_sum_depth)(int64_t n);  // depth of weighted_sum_f32 over n guide rows
};

// The table for an ISA the CPU supports (throws tp::Error otherwise); selector_kernels() is the active ISA's.
const SelectorKernels& selector_kernels(Isa isa);
const SelectorKernels& selector_kernels();

namespace kern {
// Constant-initialised data in the ISA files (naming them runs no ISA code).
extern const SelectorKernels kSelectorKernelsScalar;
extern const SelectorKernels kSelectorKernelsAvx2;
extern const SelectorKernels kSelectorKernelsAvx512;
}  // namespace kern

}  // namespace tp

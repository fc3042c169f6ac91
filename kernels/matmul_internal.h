// Internal interface between the one matmul driver (kernels/matmul.cpp, baseline ISA) and the per-ISA kernel files
// (kernels/matmul_<isa>.cpp, compiled with their own -m flags). The driver owns every loop: argument checks, path
// choice, the split over threads, the cache blocking (NC x KC blocks of weight panels, MR-row blocks of activations),
// per-thread scratch. An ISA file provides only what needs its instructions: micro-kernels, activation preparation
// (packing, bf16 rounding, int8 quantisation) and dequantisation, gathered in one constant table per ISA. A new ISA
// or weight format is one table entry and its functions.
//
// This header must stay free of inline functions and templates: the ISA files include it, and an inline function
// compiled there with AVX-512 enabled could be the copy the linker keeps for the whole program. For the same reason
// the ISA files use no standard-library templates; all scratch memory is allocated by the driver.
#pragma once
#include <cstddef>
#include <cstdint>

#include "formats/ggml_types.h"

namespace tp {
namespace kern {

// ---- weight panels (kernels/pack.cpp; docs/gguf-layout.md "Kernel panel layout") ----
// A panel holds kPanel output columns; columns past N are zero. Every ISA reads the same layout; a micro-kernel
// covers one or two adjacent panels (the second at +panel_stride bytes). Offsets inside a panel:
//  F32:  k-major, 64 bytes per k: float [k][16].
//  BF16: 64 bytes per k pair p: uint32 [p][16], low half bf16 of k = 2p, high half k = 2p + 1 (K padded to even).
//  Q8:   records of two 32-blocks (the last record of an odd count holds one): 64 bytes of f16 scales
//        (d[block 0][16], d[block 1][16]) then 512 bytes per block: uint8 [group g < 8][16][4] = q + 128 of
//        k = 4 g .. 4 g + 3.
//  Q4:   the same records with 256 bytes per block: byte [pair j < 4][16][4] holds group 2 j in its low nibble and
//        group 2 j + 1 in its high nibble, each the unsigned nibble q (weight = d * (q - 8)).
constexpr int kPanel = 16;
// The AVX-512 micro-kernels prefetch each weight panel this many bytes ahead of the line they read. On the small-M
// path the panels stream from DRAM once per call, and the hardware prefetcher alone leaves the loads waiting
// (measured on the 2-core EPYC (Zen 5) with M = 10, K = 1024, one thread, CPU time: f32 +25-35 %, bf16 / q8 about
// +10-20 %; 8 KB was worse than 4 KB). Harmless elsewhere: panels of the blocked path are already in cache, and a
// prefetch past the end of a buffer cannot fault.
constexpr int kPrefetchBytes = 4096;
constexpr int kQ8BlockData = 512;  // bytes of one 32-block of one panel
constexpr int kQ4BlockData = 256;
constexpr int kQRecordHeader = 64;   // f16 scales of two blocks, 16 columns each
constexpr int kQ8Record = kQRecordHeader + 2 * kQ8BlockData;  // 1088
constexpr int kQ4Record = kQRecordHeader + 2 * kQ4BlockData;  // 576

// Bytes of one panel over depth kc (kc even for BF16, a multiple of 64 for Q8 / Q4 unless it reaches K), and the
// byte offset of depth k0 inside a panel (k0 a multiple of the kernels' KC).
size_t panel_bytes(int fmt, int64_t kc);
size_t panel_offset(int fmt, int64_t k0);

// Packs columns [n0, n0 + 16 * panels) x depth [k0, k0 + kc) of a row-major weight matrix of type t (row stride
// w_stride) into consecutive panels of depth kc; columns >= N are zero. For BF16 and int8 types; f32 packing uses
// the ISA's transpose (F32Kernels).
void pack_panels(GGMLType t, const uint8_t* w, size_t w_stride, int64_t N, int64_t n0, int64_t panels, int64_t k0,
                 int64_t kc, uint8_t* dst);
// Memory for PackedWeights (64-byte aligned, huge pages when large; freed with std::free). Null when out of memory.
uint8_t* alloc_panels(size_t bytes);

// ---- activations ----
// Prepared activation layouts (per row block of `rows` <= mr rows, depth kc, written by prep_a):
//  F32:          float [k][rows]; AVX-512: float [row][kc_max], rows kc_max apart whatever kc is (a plain copy).
//  BF16 native (AVX512_BF16): uint32 [row][kc_max / 2], the bf16 pairs (k = 2p low half, 2p + 1 high half) of
//                each row, rows kc_max / 2 pairs apart whatever kc is (a row-major copy: no transpose).
//  BF16 emulated: float [p][rows][2], the same values widened.
//  int8 (Q8, Q4): per 32-block: int32 corr[rows] (= -offset * sum q, offset 128 for Q8, 8 for Q4), float d[rows],
//                then int8 [group < 8][rows][4] (VNNI, scalar) or int16 [group < 8][rows][4] (AVX2).

struct MatmulProblem {
    const float* x;
    int64_t M, ldx;
    GGMLType type;
    const uint8_t* w;   // row n starts at w + n * w_stride
    size_t w_stride;    // bytes per weight row (ggml_row_size(type, K))
    int64_t N, K;
    const float* bias;  // may be null
    float* y;
    int64_t ldy;
};

// One compute format on one ISA. Every element's result is a fixed function of its x row, its W row and K (a fixed
// k order in a fixed code path), so the tile and thread split chosen by the driver never changes a bit.
struct FormatKernels {
    // Blocking: micro-tile mr rows x nr columns (nr = kPanel or 2 kPanel), K block kc, N block nc (a multiple of
    // nr). kc: a multiple of 64 (so int8 blocks pair up in records).
    int mr, nr, kc, nc;
    // Bytes of prepared activations per row and 32 k (headers included): f32 128, bf16 native 64, emulated 128,
    // int8 40 (int16: 72).
    int a_bytes_per_32;
    // x rows [0, rows) x [0, kc) (x already offset to k0) -> ap (this kernel's layout above).
    void (*prep_a)(int rows, const float* x, int64_t ldx, int kc, void* ap);
    // c[i, j] (i < rows <= mr, j < nv <= nr) = (accumulate ? c : 0) + the format's product over depth kc of the row
    // block's prepared activations ap with the panel(s) at bp (columns 16..31, read only when nv > 16, at
    // bp + panel_stride), then + bias[j] when bias is given.
    void (*ukernel)(int rows, int kc, const void* ap, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc,
                    int nv, bool accumulate, const float* bias);
};

// f32 helpers: packing f32 / f16 weight rows into f32 panels.
struct F32Helpers {
    // Widens elements [k0, k0 + len) of one weight row to f32 (block types: k0, len multiples of 32).
    void (*dequant)(GGMLType t, const uint8_t* row, int64_t k0, int64_t len, float* dst);
    // dst[k * kPanel + j] = rows[j][k] for j < kPanel, k < kc.
    void (*transpose_panel)(const float* const* rows, int kc, float* dst);
};

// Pointers (addresses of constants are constant expressions), so every table is constant-initialised.
struct IsaKernels {
    const char* name;
    const FormatKernels* fmt[4];  // by ComputeFormat: F32, BF16, Q8, Q4
    const F32Helpers* f32;
};

// Defined in the ISA files as constant-initialised data (no code runs to create them), so naming them is safe on
// any CPU; their functions are called only when the dispatcher selected that ISA. Levels without a kernel of their
// own for a format reuse a lower level's functions (e.g. AVX-512 without VNNI uses the AVX2 int8 kernels).
extern const IsaKernels kKernelsScalar;
extern const IsaKernels kKernelsAvx2;
extern const IsaKernels kKernelsAvx512;
extern const IsaKernels kKernelsAvx512Vnni;
extern const IsaKernels kKernelsAvx512Bf16;

// Building blocks the ISA tables share (defined in the lower-level files).
extern const FormatKernels kScalarF32, kScalarBf16, kScalarQ8, kScalarQ4;
extern const FormatKernels kAvx2F32, kAvx2Bf16, kAvx2Q8, kAvx2Q4;
extern const FormatKernels kAvx512F32;
extern const FormatKernels kAvx512Bf16;
extern const FormatKernels kAvx512VnniQ8, kAvx512VnniQ4;
extern const F32Helpers kScalarF32Helpers, kAvx2F32Helpers, kAvx512F32Helpers;


}  // namespace kern

// The references of kernels/kernels.h (defined in kernels/pack.cpp), declared here too so that ISA files need not
// include the public header.
uint16_t round_bf16(float x);
int quantize_act_block(const float* x, int8_t* q, float* d);

}  // namespace tp

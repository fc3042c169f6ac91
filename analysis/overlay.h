// Token overlays (`thinkproprio overlay`, docs/overlay.md): both camera views side by side at a readable scale, the
// visual-token grid drawn faintly, each kept patch tinted by the branch that kept it (instruction only, proprio
// only, both; Okabe-Ito colours, told apart with every common colour-vision deficiency), a legend with the counts and
// the step, the instruction as a caption. Plus a contact sheet of several steps of an episode.
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "runtime/image.h"

namespace tp {

// What one overlay shows.
struct OverlayFrame {
    const RgbImage* static_view = nullptr;
    const RgbImage* gripper_view = nullptr;
    int n_visual_tokens = 0;               // N_v = 2 (1 + g * g)
    std::vector<int> kept_lang, kept_prop;  // indices into the N_v visual tokens
    std::string instruction;
    int step = -1, n_steps = 0;            // step < 0: a single observation (no step in the legend)
};

enum TokenSource { kSourceNone = 0, kSourceLangOnly = 1, kSourcePropOnly = 2, kSourceBoth = 3 };

struct OverlayStyle {
    int view_px = 448;          // each view is drawn view_px x view_px
    double tint_alpha = 0.45;   // kept patch pixel = round((1 - a) image + a colour)
    double grid_alpha = 0.30;   // grid line pixel = round((1 - a) pixel + a white)
    // RGB, indexed by TokenSource (kSourceNone unused): orange, sky blue, bluish green (Okabe & Ito 2008).
    std::array<std::array<uint8_t, 3>, 4> colours{{{0, 0, 0}, {230, 159, 0}, {86, 180, 233}, {0, 158, 115}}};
};

// Where things are in a rendered overlay (also what the tests check pixels against).
struct OverlayLayout {
    int width = 0, height = 0;
    int view_x[2] = {0, 0}, view_y = 0;  // top-left corner of each view's image area
    int view_px = 0, grid = 0;
    // Pixel span of grid cell index i along an axis of the view: [cell_begin(i), cell_begin(i + 1)).
    int cell_begin(int i) const { return i * view_px / grid; }
    bool grid_line(int offset) const;  // whether the pixel offset (0 .. view_px - 1) lies on a drawn grid line
};

// Source of every visual token (kSourceNone when not kept).
std::vector<TokenSource> token_sources(int n_visual_tokens, const std::vector<int>& kept_lang,
                                       const std::vector<int>& kept_prop);

OverlayLayout overlay_layout(const OverlayFrame& f, const OverlayStyle& style = {});
RgbImage render_overlay(const OverlayFrame& f, const OverlayStyle& style = {});

// Frames of n evenly spaced steps of an n_steps-long episode: round(i (n_steps - 1) / (n - 1)), i = 0 .. n - 1
// (duplicates dropped when n > n_steps).
std::vector<int> evenly_spaced_steps(int n_steps, int n);

// The frames (same instruction, same N_v) as tiles of both views at view_px / 2 each, two tiles per row, each
// labelled with its step and counts, under one caption and legend.
RgbImage render_contact_sheet(const std::vector<OverlayFrame>& frames, const OverlayStyle& style = {});

// PNG written atomically (temp file + rename); errors name the path.
void write_png(const std::string& path, const RgbImage& img);

}  // namespace tp

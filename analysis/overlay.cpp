#include "analysis/overlay.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "analysis/results.h"
#include "formats/atomic_file.h"
#include "base/error.h"
#include "runtime/image_tokens.h"

namespace tp {
namespace {

const cv::Scalar kText(30, 30, 30), kMuted(110, 110, 110), kBackground(250, 250, 250);  // RGB (the canvas is RGB)
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr int kMargin = 12;

uint8_t blend(uint8_t a, uint8_t b, double alpha) {
    return static_cast<uint8_t>(std::lround((1.0 - alpha) * a + alpha * b));
}

int text_width(const std::string& s, double scale, int thickness = 1) {
    int baseline = 0;
    return cv::getTextSize(s, kFont, scale, thickness, &baseline).width;
}

void put_text(cv::Mat& canvas, const std::string& s, int x, int baseline_y, double scale, const cv::Scalar& colour,
              int thickness = 1) {
    cv::putText(canvas, s, cv::Point(x, baseline_y), kFont, scale, colour, thickness, cv::LINE_AA);
}

// The preferred text scale, or a smaller one that fits max_width pixels.
double fit_scale(const std::string& s, double preferred, int max_width) {
    const int w = text_width(s, preferred);
    return w <= max_width ? preferred : preferred * max_width / w;
}

// Greedy word wrap to max_width pixels.
std::vector<std::string> wrap(const std::string& text, double scale, int max_width) {
    std::vector<std::string> lines;
    std::string line, word;
    auto flush_word = [&] {
        if (word.empty()) return;
        const std::string candidate = line.empty() ? word : line + " " + word;
        if (!line.empty() && text_width(candidate, scale) > max_width) {
            lines.push_back(line);
            line = word;
        } else {
            line = candidate;
        }
        word.clear();
    };
    for (char c : text) {
        if (c == ' ' || c == '\t') flush_word();
        else word += c;
    }
    flush_word();
    if (!line.empty() || lines.empty()) lines.push_back(line);
    return lines;
}

cv::Mat to_mat(const RgbImage& img) {
    return cv::Mat(img.height, img.width, CV_8UC3, const_cast<uint8_t*>(img.rgb.data())).clone();
}

// The canvas is one continuous RGB buffer (made by the cv::Mat constructor, drawn into in place).
RgbImage from_mat(const cv::Mat& m) {
    if (!m.isContinuous() || m.type() != CV_8UC3) fail("overlay: internal canvas is not continuous 8-bit RGB");
    RgbImage img;
    img.width = m.cols;
    img.height = m.rows;
    img.rgb.assign(m.data, m.data + m.total() * 3);
    return img;
}

// Grid line positions of a px-wide view with g cells: both borders and every interior cell boundary.
bool on_grid_line(int offset, int px, int g) {
    if (offset == 0 || offset == px - 1) return true;
    for (int i = 1; i < g; ++i)
        if (offset == i * px / g) return true;
    return false;
}

// One view at (x, y), px x px: the image scaled (nearest for integer factors, so 224 -> 448 stays crisp), each kept
// cell tinted with its branch colour, then the grid lines.
void draw_view(cv::Mat& canvas, int x, int y, int px, const RgbImage& view, const std::vector<TokenSource>& sources,
               int view_index, int grid, const OverlayStyle& style) {
    cv::Mat src = to_mat(view), scaled;
    const int interp = px % view.width == 0 ? cv::INTER_NEAREST : px < view.width ? cv::INTER_AREA : cv::INTER_LINEAR;
    cv::resize(src, scaled, cv::Size(px, px), 0, 0, interp);
    const int per_view = visual_tokens_per_view(grid);
    for (int r = 0; r < grid; ++r)
        for (int c = 0; c < grid; ++c) {
            const TokenSource s = sources[static_cast<size_t>(view_index * per_view + 1 + r * grid + c)];
            if (s == kSourceNone) continue;
            const auto& col = style.colours[s];
            for (int py = r * px / grid; py < (r + 1) * px / grid; ++py)
                for (int pxx = c * px / grid; pxx < (c + 1) * px / grid; ++pxx) {
                    uint8_t* p = scaled.ptr<uint8_t>(py) + pxx * 3;
                    for (int k = 0; k < 3; ++k) p[k] = blend(p[k], col[k], style.tint_alpha);
                }
        }
    for (int py = 0; py < px; ++py)
        for (int pxx = 0; pxx < px; ++pxx)
            if (on_grid_line(py, px, grid) || on_grid_line(pxx, px, grid)) {
                uint8_t* p = scaled.ptr<uint8_t>(py) + pxx * 3;
                for (int k = 0; k < 3; ++k) p[k] = blend(p[k], 255, style.grid_alpha);
            }
    scaled.copyTo(canvas(cv::Rect(x, y, px, px)));
}

cv::Scalar colour_of(const OverlayStyle& style, TokenSource s) {
    return cv::Scalar(style.colours[s][0], style.colours[s][1], style.colours[s][2]);
}

// A filled swatch with a thin dark edge, then a label; returns the x after it.
int swatch(cv::Mat& canvas, int x, int baseline_y, const cv::Scalar& colour, const std::string& label, double scale) {
    const int h = static_cast<int>(std::lround(22 * scale));
    cv::rectangle(canvas, cv::Rect(x, baseline_y - h, h, h), colour, cv::FILLED);
    cv::rectangle(canvas, cv::Rect(x, baseline_y - h, h, h), kMuted, 1);
    x += h + 6;
    put_text(canvas, label, x, baseline_y, scale, kText);
    return x + text_width(label, scale) + 18;
}

struct Counts {
    int lang_only = 0, prop_only = 0, both = 0, lang = 0, prop = 0, kept = 0;
};
Counts count_sources(const std::vector<TokenSource>& s) {
    Counts c;
    for (TokenSource t : s) {
        c.lang_only += t == kSourceLangOnly;
        c.prop_only += t == kSourcePropOnly;
        c.both += t == kSourceBoth;
    }
    c.lang = c.lang_only + c.both;
    c.prop = c.prop_only + c.both;
    c.kept = c.lang + c.prop_only;
    return c;
}

// "mean token: kept (instruction only)" for a view, as a swatch or a muted "not kept".
void mean_token_label(cv::Mat& canvas, int x, int baseline_y, TokenSource s, const OverlayStyle& style, double scale) {
    static const char* names[] = {"", "instruction only", "proprio only", "both"};
    if (s == kSourceNone) {
        put_text(canvas, "mean token: not kept", x, baseline_y, scale, kMuted);
        return;
    }
    swatch(canvas, x, baseline_y, colour_of(style, s), std::string("mean token: ") + names[s], scale);
}

int caption_height(const std::vector<std::string>& lines) { return static_cast<int>(lines.size()) * 26 + 6; }

void draw_caption(cv::Mat& canvas, const std::vector<std::string>& lines, int y) {
    for (size_t i = 0; i < lines.size(); ++i)
        put_text(canvas, lines[i], kMargin, y + 20 + static_cast<int>(i) * 26, 0.65, kText, 1);
}

std::string caption_text(const std::string& instruction) {
    return instruction.empty() ? "(empty instruction)" : "\"" + instruction + "\"";
}

}  // namespace

bool OverlayLayout::grid_line(int offset) const { return on_grid_line(offset, view_px, grid); }

std::vector<TokenSource> token_sources(int n_visual_tokens, const std::vector<int>& kept_lang,
                                       const std::vector<int>& kept_prop) {
    std::vector<TokenSource> s(static_cast<size_t>(n_visual_tokens), kSourceNone);
    auto mark = [&](const std::vector<int>& idx, int bit, const char* what) {
        for (int i : idx) {
            if (i < 0 || i >= n_visual_tokens) fail("overlay: ", what, " index ", i, " is outside [0, ", n_visual_tokens, ")");
            s[static_cast<size_t>(i)] = static_cast<TokenSource>(s[static_cast<size_t>(i)] | bit);
        }
    };
    mark(kept_lang, kSourceLangOnly, "kept lang");
    mark(kept_prop, kSourcePropOnly, "kept prop");
    return s;
}

OverlayLayout overlay_layout(const OverlayFrame& f, const OverlayStyle& style) {
    OverlayLayout L;
    L.grid = visual_grid_from_count(f.n_visual_tokens, "overlay");
    L.view_px = style.view_px;
    L.width = 3 * kMargin + 2 * style.view_px;
    const auto lines = wrap(caption_text(f.instruction), 0.65, L.width - 2 * kMargin);
    L.view_y = kMargin + caption_height(lines) + 30;
    L.view_x[0] = kMargin;
    L.view_x[1] = 2 * kMargin + style.view_px;
    L.height = L.view_y + style.view_px + 16 + 2 * 28 + kMargin;
    return L;
}

RgbImage render_overlay(const OverlayFrame& f, const OverlayStyle& style) {
    if (!f.static_view || !f.gripper_view) fail("overlay: missing view image");
    const OverlayLayout L = overlay_layout(f, style);
    const std::vector<TokenSource> sources = token_sources(f.n_visual_tokens, f.kept_lang, f.kept_prop);
    const int per_view = visual_tokens_per_view(L.grid);
    cv::Mat canvas(L.height, L.width, CV_8UC3, kBackground);
    const auto lines = wrap(caption_text(f.instruction), 0.65, L.width - 2 * kMargin);
    draw_caption(canvas, lines, kMargin);
    const RgbImage* views[2] = {f.static_view, f.gripper_view};
    const char* names[2] = {"static camera", "gripper camera"};
    for (int v = 0; v < 2; ++v) {
        put_text(canvas, names[v], L.view_x[v], L.view_y - 9, 0.55, kText);
        mean_token_label(canvas, L.view_x[v] + text_width(names[v], 0.55) + 24, L.view_y - 9,
                         sources[static_cast<size_t>(v * per_view)], style, 0.5);
        draw_view(canvas, L.view_x[v], L.view_y, L.view_px, *views[v], sources, v, L.grid, style);
    }
    const Counts c = count_sources(sources);
    int y = L.view_y + L.view_px + 16 + 20;
    int x = kMargin;
    x = swatch(canvas, x, y, colour_of(style, kSourceLangOnly), "instruction only: " + std::to_string(c.lang_only), 0.6);
    x = swatch(canvas, x, y, colour_of(style, kSourcePropOnly), "proprio only: " + std::to_string(c.prop_only), 0.6);
    swatch(canvas, x, y, colour_of(style, kSourceBoth), "both: " + std::to_string(c.both), 0.6);
    y += 28;
    std::string summary = "kept " + std::to_string(c.kept) + " of " + std::to_string(f.n_visual_tokens) +
                          " visual tokens (instruction branch " + std::to_string(c.lang) + ", proprio branch " +
                          std::to_string(c.prop) + ")";
    if (f.step >= 0) summary += "   step " + std::to_string(f.step) + " / " + std::to_string(f.n_steps - 1);
    put_text(canvas, summary, kMargin, y, 0.55, kText);
    return from_mat(canvas);
}

std::vector<int> evenly_spaced_steps(int n_steps, int n) {
    std::vector<int> out;
    if (n_steps <= 0 || n <= 0) return out;
    for (int i = 0; i < n; ++i) {
        const int s = n == 1 ? 0 : static_cast<int>(std::lround(static_cast<double>(i) * (n_steps - 1) / (n - 1)));
        if (out.empty() || out.back() != s) out.push_back(s);
    }
    return out;
}

RgbImage render_contact_sheet(const std::vector<OverlayFrame>& frames, const OverlayStyle& style) {
    if (frames.empty()) fail("contact sheet: no frames");
    const int grid = visual_grid_from_count(frames[0].n_visual_tokens, "contact sheet");
    const int per_view = visual_tokens_per_view(grid);
    const int px = style.view_px / 2, gap = 4, tile_w = 2 * px + gap, label_h = 24, tiles_per_row = 2;
    bool same_instruction = true;
    for (const auto& f : frames) {
        if (f.n_visual_tokens != frames[0].n_visual_tokens) fail("contact sheet: frames with different N_v");
        same_instruction = same_instruction && f.instruction == frames[0].instruction;
    }
    const int width = kMargin + tiles_per_row * (tile_w + kMargin);
    const auto lines = wrap(same_instruction ? caption_text(frames[0].instruction) : "(instruction per step)", 0.65,
                            width - 2 * kMargin);
    const int legend_y = kMargin + caption_height(lines) + 20;
    const int tiles_y = legend_y + 36;
    const int rows = (static_cast<int>(frames.size()) + tiles_per_row - 1) / tiles_per_row;
    const int tile_h = label_h + px + (same_instruction ? 0 : 20);
    const int height = tiles_y + rows * (tile_h + kMargin);
    cv::Mat canvas(height, width, CV_8UC3, kBackground);
    draw_caption(canvas, lines, kMargin);
    int x = kMargin;
    x = swatch(canvas, x, legend_y, colour_of(style, kSourceLangOnly), "instruction only", 0.55);
    x = swatch(canvas, x, legend_y, colour_of(style, kSourcePropOnly), "proprio only", 0.55);
    swatch(canvas, x, legend_y, colour_of(style, kSourceBoth), "both", 0.55);
    const std::string note = "each tile: static | gripper view; a corner square: the view's mean token is kept";
    put_text(canvas, note, kMargin, legend_y + 22, fit_scale(note, 0.45, width - 2 * kMargin), kMuted);
    for (size_t i = 0; i < frames.size(); ++i) {
        const OverlayFrame& f = frames[i];
        if (!f.static_view || !f.gripper_view) fail("contact sheet: missing view image");
        const int tx = kMargin + static_cast<int>(i % tiles_per_row) * (tile_w + kMargin);
        const int ty = tiles_y + static_cast<int>(i / tiles_per_row) * (tile_h + kMargin);
        const auto sources = token_sources(f.n_visual_tokens, f.kept_lang, f.kept_prop);
        const Counts c = count_sources(sources);
        std::string label = f.step >= 0 ? "step " + std::to_string(f.step) + "/" + std::to_string(f.n_steps - 1) + "   " : "";
        label += "kept " + std::to_string(c.kept) + " = " + std::to_string(c.lang_only) + " instr + " +
                 std::to_string(c.prop_only) + " prop + " + std::to_string(c.both) + " both";
        put_text(canvas, label, tx, ty + 17, fit_scale(label, 0.5, tile_w), kText);
        int vy = ty + label_h;
        if (!same_instruction) {
            const std::string text = caption_text(f.instruction);
            put_text(canvas, text, tx, ty + label_h + 14, fit_scale(text, 0.45, tile_w), kMuted);
            vy += 20;
        }
        draw_view(canvas, tx, vy, px, *f.static_view, sources, 0, grid, style);
        draw_view(canvas, tx + px + gap, vy, px, *f.gripper_view, sources, 1, grid, style);
        // the views' mean tokens: a corner mark in the branch colour when kept
        for (int v = 0; v < 2; ++v) {
            const TokenSource s = sources[static_cast<size_t>(v * per_view)];
            if (s == kSourceNone) continue;
            const int mx = tx + v * (px + gap) + px - 14;
            cv::rectangle(canvas, cv::Rect(mx, vy + 4, 10, 10), colour_of(style, s), cv::FILLED);
            cv::rectangle(canvas, cv::Rect(mx, vy + 4, 10, 10), kText, 1);
        }
    }
    return from_mat(canvas);
}

void write_png(const std::string& path, const RgbImage& img) {
    cv::Mat rgb(img.height, img.width, CV_8UC3, const_cast<uint8_t*>(img.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    std::vector<uint8_t> buf;
    if (!cv::imencode(".png", bgr, buf, {cv::IMWRITE_PNG_COMPRESSION, 9})) fail(path, ": PNG encoding failed");
    AtomicFile f(path);
    f.write(buf.data(), buf.size());
    f.commit();
}

}  // namespace tp

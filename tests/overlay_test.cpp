// Token overlays (analysis/overlay.h): a known mask gives the documented tint at exactly the kept patches' pixels and
// none elsewhere; the image under the tint is the view scaled as documented; the PNG round-trips.
#include <filesystem>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "analysis/overlay.h"
#include "base/error.h"
#include "tests/test_util.h"

namespace {

tp::RgbImage pattern(int size, int seed) {
    tp::RgbImage img;
    img.width = img.height = size;
    img.rgb.resize(static_cast<size_t>(size) * size * 3);
    for (int y = 0; y < size; ++y)
        for (int x = 0; x < size; ++x)
            for (int c = 0; c < 3; ++c)
                img.rgb[(static_cast<size_t>(y) * size + x) * 3 + c] = static_cast<uint8_t>((x * 3 + y * 5 + c * 70 + seed) & 255);
    return img;
}

const uint8_t* px(const tp::RgbImage& img, int x, int y) { return &img.rgb[(static_cast<size_t>(y) * img.width + x) * 3]; }

TEST(Overlay, KnownMaskTintsExactlyTheKeptPatches) {
    const tp::RgbImage st = pattern(224, 0), gr = pattern(224, 99);
    // N_v = 100: each view is its mean token then a 7 x 7 grid. Static token 1 = cell (0, 0), lang only; static
    // token 1 + 1 * 7 + 1 = 9 = cell (1, 1), both; gripper token 50 + 1 + 3 * 7 + 4 = 76 = cell (3, 4), prop only;
    // static token 0 (the mean token, no patch) lang only; gripper token 50 + 1 + 48 = 99 = cell (6, 6), lang only.
    tp::OverlayFrame f;
    f.static_view = &st;
    f.gripper_view = &gr;
    f.n_visual_tokens = 100;
    f.kept_lang = {0, 1, 9, 99};
    f.kept_prop = {9, 76};
    f.instruction = "push the red block to the left";
    f.step = 3;
    f.n_steps = 10;
    tp::OverlayFrame empty = f;
    empty.kept_lang.clear();
    empty.kept_prop.clear();
    const tp::OverlayStyle style;
    const tp::OverlayLayout L = tp::overlay_layout(f, style);
    ASSERT_EQ(L.grid, 7);
    ASSERT_EQ(L.view_px, 448);
    const tp::RgbImage out = tp::render_overlay(f, style), base = tp::render_overlay(empty, style);
    ASSERT_EQ(out.width, L.width);
    ASSERT_EQ(out.height, L.height);
    ASSERT_EQ(base.width, out.width);
    ASSERT_EQ(base.height, out.height);

    // expected source per (view, cell)
    auto source_of = [](int view, int row, int col) {
        if (view == 0 && row == 0 && col == 0) return tp::kSourceLangOnly;
        if (view == 0 && row == 1 && col == 1) return tp::kSourceBoth;
        if (view == 1 && row == 3 && col == 4) return tp::kSourcePropOnly;
        if (view == 1 && row == 6 && col == 6) return tp::kSourceLangOnly;
        return tp::kSourceNone;
    };
    long tinted = 0, untouched = 0;
    for (int v = 0; v < 2; ++v) {
        const tp::RgbImage& view = v == 0 ? st : gr;
        for (int y = 0; y < L.view_px; ++y)
            for (int x = 0; x < L.view_px; ++x) {
                if (L.grid_line(x) || L.grid_line(y)) continue;
                const uint8_t* b = px(base, L.view_x[v] + x, L.view_y + y);
                const uint8_t* o = px(out, L.view_x[v] + x, L.view_y + y);
                // under the tint: the view scaled 224 -> 448 by pixel doubling (nearest, an integer factor)
                const uint8_t* src = px(view, x / 2, y / 2);
                ASSERT_TRUE(b[0] == src[0] && b[1] == src[1] && b[2] == src[2]) << "view " << v << " x " << x << " y " << y;
                int row = -1, col = -1;
                for (int i = 0; i < L.grid; ++i) {
                    if (y >= L.cell_begin(i) && y < L.cell_begin(i + 1)) row = i;
                    if (x >= L.cell_begin(i) && x < L.cell_begin(i + 1)) col = i;
                }
                const tp::TokenSource s = source_of(v, row, col);
                for (int c = 0; c < 3; ++c) {
                    const int want = s == tp::kSourceNone
                                         ? b[c]
                                         : static_cast<int>(std::lround((1 - style.tint_alpha) * b[c] +
                                                                        style.tint_alpha * style.colours[s][c]));
                    ASSERT_EQ(o[c], want) << "view " << v << " x " << x << " y " << y << " channel " << c;
                }
                (s == tp::kSourceNone ? untouched : tinted) += 1;
            }
    }
    // 4 kept cells of 64 x 64 pixels, less the grid lines through them
    EXPECT_GT(tinted, 4 * 60 * 60);
    EXPECT_LT(tinted, 4 * 64 * 64);
    EXPECT_GT(untouched, 2 * 440 * 440 - 4 * 64 * 64 - 20000);
    // grid lines are drawn (lighter than the image under them) in both renders alike
    const uint8_t* g = px(base, L.view_x[0] + L.cell_begin(3), L.view_y + 100);
    const uint8_t* u = px(st, L.cell_begin(3) / 2, 50);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(g[c], static_cast<int>(std::lround((1 - style.grid_alpha) * u[c] + style.grid_alpha * 255)));
}

TEST(Overlay, TokenSources) {
    auto s = tp::token_sources(10, {1, 2}, {2, 3});
    EXPECT_EQ(s[0], tp::kSourceNone);
    EXPECT_EQ(s[1], tp::kSourceLangOnly);
    EXPECT_EQ(s[2], tp::kSourceBoth);
    EXPECT_EQ(s[3], tp::kSourcePropOnly);
    EXPECT_THROW(tp::token_sources(10, {10}, {}), tp::Error);
}

TEST(Overlay, EvenlySpacedSteps) {
    EXPECT_EQ(tp::evenly_spaced_steps(34, 6), (std::vector<int>{0, 7, 13, 20, 26, 33}));
    EXPECT_EQ(tp::evenly_spaced_steps(3, 5), (std::vector<int>{0, 1, 2}));
    EXPECT_EQ(tp::evenly_spaced_steps(10, 1), (std::vector<int>{0}));
    EXPECT_TRUE(tp::evenly_spaced_steps(10, 0).empty());
}

TEST(Overlay, PngRoundTripsAndContactSheetRenders) {
    const tp::RgbImage st = pattern(200, 1), gr = pattern(200, 2);  // not a divisor of 448: scaled, not doubled
    std::vector<tp::OverlayFrame> frames(3);
    for (int i = 0; i < 3; ++i) {
        frames[i].static_view = &st;
        frames[i].gripper_view = &gr;
        frames[i].n_visual_tokens = 100;
        frames[i].kept_lang = {i, 10 + i};
        frames[i].kept_prop = {60 + i};
        frames[i].instruction = "move to the pink block";
        frames[i].step = i * 4;
        frames[i].n_steps = 9;
    }
    const tp::RgbImage sheet = tp::render_contact_sheet(frames);
    EXPECT_EQ(sheet.width, 12 + 2 * (2 * 224 + 4 + 12));
    const std::string dir = tp_test::temp_dir("overlay");
    const std::string path = dir + "/sheet.png";
    tp::write_png(path, sheet);
    cv::Mat back = cv::imread(path, cv::IMREAD_COLOR);
    ASSERT_EQ(back.cols, sheet.width);
    ASSERT_EQ(back.rows, sheet.height);
    for (int y = 0; y < back.rows; y += 7)
        for (int x = 0; x < back.cols; x += 5) {
            const cv::Vec3b bgr = back.at<cv::Vec3b>(y, x);
            const uint8_t* p = px(sheet, x, y);
            ASSERT_TRUE(bgr[2] == p[0] && bgr[1] == p[1] && bgr[0] == p[2]) << x << "," << y;
        }
    EXPECT_EQ(tp_test::list_dir(dir).size(), 1u);  // no temporary left behind
    try {
        tp::write_png(dir + "/no-such-folder/x.png", sheet);
        ADD_FAILURE() << "no error";
    } catch (const tp::Error& e) {
        EXPECT_NE(std::string(e.what()).find("no-such-folder/x.png"), std::string::npos) << e.what();
    }
    frames[1].n_visual_tokens = 102;
    EXPECT_THROW(tp::render_contact_sheet(frames), tp::Error);
}

}  // namespace

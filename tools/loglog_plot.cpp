#include "tools/loglog_plot.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "formats/atomic_file.h"
#include "base/error.h"

namespace tp_cli {
namespace {

const int kFont = cv::FONT_HERSHEY_SIMPLEX;
const cv::Scalar kBlack(0, 0, 0), kGrid(225, 225, 225), kMinorGrid(242, 242, 242), kAxis(60, 60, 60);

// Distinguishable on white (BGR), then marker shapes, cycled independently so neighbours differ in both.
const cv::Scalar kColors[] = {{180, 119, 31}, {14, 127, 255}, {44, 160, 44},  {40, 39, 214},  {189, 103, 148},
                              {75, 86, 140},  {194, 119, 227}, {127, 127, 127}, {34, 189, 188}, {207, 190, 23}};
const int kMarkers[] = {-1 /* filled circle */, cv::MARKER_SQUARE, cv::MARKER_TRIANGLE_UP, cv::MARKER_DIAMOND,
                        cv::MARKER_TILTED_CROSS, cv::MARKER_STAR, cv::MARKER_TRIANGLE_DOWN, cv::MARKER_CROSS};

void draw_marker(cv::Mat& img, cv::Point p, int kind, const cv::Scalar& color) {
    if (kind < 0)
        cv::circle(img, p, 5, color, cv::FILLED, cv::LINE_AA);
    else
        cv::drawMarker(img, p, color, kind, 13, 2, cv::LINE_AA);
}

// "10" with the exponent as a superscript; anchor is the text's bottom-left (align: 0 left, 1 centre, 2 right).
void draw_power_of_ten(cv::Mat& img, int exponent, cv::Point anchor, int align) {
    const std::string base = "10", exp = std::to_string(exponent);
    int bl = 0;
    const cv::Size sb = cv::getTextSize(base, kFont, 0.55, 1, &bl), se = cv::getTextSize(exp, kFont, 0.42, 1, &bl);
    const int w = sb.width + se.width + 1;
    const int x = align == 0 ? anchor.x : (align == 1 ? anchor.x - w / 2 : anchor.x - w);
    cv::putText(img, base, {x, anchor.y}, kFont, 0.55, kBlack, 1, cv::LINE_AA);
    cv::putText(img, exp, {x + sb.width + 1, anchor.y - sb.height + 4}, kFont, 0.42, kBlack, 1, cv::LINE_AA);
}

void centered_text(cv::Mat& img, const std::string& s, cv::Point centre, double scale, int thickness) {
    int bl = 0;
    const cv::Size sz = cv::getTextSize(s, kFont, scale, thickness, &bl);
    cv::putText(img, s, {centre.x - sz.width / 2, centre.y + sz.height / 2}, kFont, scale, kBlack, thickness,
                cv::LINE_AA);
}

}  // namespace

void write_loglog_png(const LogLogPlot& plot, const std::string& path) {
    const int W = plot.width, H = plot.height;
    cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
    const int left = 100, right = W - 300, top = 75, bottom = H - 85;  // the plot area; the legend sits right

    // Data range in decades (at least one decade on each axis).
    double lx0 = 1e300, lx1 = -1e300, ly0 = 1e300, ly1 = -1e300;
    for (const auto& s : plot.series)
        for (size_t i = 0; i < s.x.size(); ++i)
            if (s.x[i] > 0 && s.y[i] > 0) {
                lx0 = std::min(lx0, std::log10(s.x[i]));
                lx1 = std::max(lx1, std::log10(s.x[i]));
                ly0 = std::min(ly0, std::log10(s.y[i]));
                ly1 = std::max(ly1, std::log10(s.y[i]));
            }
    if (lx0 > lx1) lx0 = 0, lx1 = 1, ly0 = -1, ly1 = 0;  // nothing to draw: empty axes
    const int dx0 = int(std::floor(lx0)), dx1 = std::max(dx0 + 1, int(std::ceil(lx1)));
    const int dy0 = int(std::floor(ly0)), dy1 = std::max(dy0 + 1, int(std::ceil(ly1)));
    auto px = [&](double x) { return int(std::lround(left + (std::log10(x) - dx0) / (dx1 - dx0) * (right - left))); };
    auto py = [&](double y) { return int(std::lround(bottom - (std::log10(y) - dy0) / (dy1 - dy0) * (bottom - top))); };

    // Grid: decades solid, 2..9 faint, ticks and labels on the axes.
    for (int d = dx0; d <= dx1; ++d) {
        for (int k = 2; k <= 9 && d < dx1; ++k) {
            const int x = px(k * std::pow(10.0, d));
            cv::line(img, {x, top}, {x, bottom}, kMinorGrid, 1);
            cv::line(img, {x, bottom}, {x, bottom + 4}, kAxis, 1);
        }
        const int x = px(std::pow(10.0, d));
        cv::line(img, {x, top}, {x, bottom}, kGrid, 1);
        cv::line(img, {x, bottom}, {x, bottom + 8}, kAxis, 1);
        draw_power_of_ten(img, d, {x, bottom + 30}, 1);
    }
    for (int d = dy0; d <= dy1; ++d) {
        for (int k = 2; k <= 9 && d < dy1; ++k) {
            const int y = py(k * std::pow(10.0, d));
            cv::line(img, {left, y}, {right, y}, kMinorGrid, 1);
            cv::line(img, {left - 4, y}, {left, y}, kAxis, 1);
        }
        const int y = py(std::pow(10.0, d));
        cv::line(img, {left, y}, {right, y}, kGrid, 1);
        cv::line(img, {left - 8, y}, {left, y}, kAxis, 1);
        draw_power_of_ten(img, d, {left - 12, y + 7}, 2);
    }
    cv::rectangle(img, {left, top}, {right, bottom}, kAxis, 1);

    // Labels: title on top, x below, y rotated on the left.
    centered_text(img, plot.title, {(left + right) / 2, 35}, 0.7, 2);
    centered_text(img, plot.x_label, {(left + right) / 2, H - 28}, 0.62, 1);
    {
        int bl = 0;
        const cv::Size sz = cv::getTextSize(plot.y_label, kFont, 0.62, 1, &bl);
        cv::Mat label(sz.height + bl + 8, sz.width + 8, CV_8UC3, cv::Scalar(255, 255, 255));
        cv::putText(label, plot.y_label, {4, sz.height + 4}, kFont, 0.62, kBlack, 1, cv::LINE_AA);
        cv::Mat rotated;
        cv::rotate(label, rotated, cv::ROTATE_90_COUNTERCLOCKWISE);
        const int y = std::max(0, (top + bottom) / 2 - rotated.rows / 2);
        const int h = std::min(rotated.rows, H - y);
        rotated(cv::Rect(0, 0, rotated.cols, h)).copyTo(img(cv::Rect(18, y, rotated.cols, h)));
    }

    // Series: lines through the points in x order, then markers on top.
    for (size_t si = 0; si < plot.series.size(); ++si) {
        const PlotSeries& s = plot.series[si];
        const cv::Scalar color = kColors[si % (sizeof kColors / sizeof kColors[0])];
        const int marker = kMarkers[si % (sizeof kMarkers / sizeof kMarkers[0])];
        std::vector<std::pair<double, double>> pts;
        for (size_t i = 0; i < s.x.size(); ++i)
            if (s.x[i] > 0 && s.y[i] > 0) pts.push_back({s.x[i], s.y[i]});
        std::sort(pts.begin(), pts.end());
        for (size_t i = 1; i < pts.size(); ++i)
            cv::line(img, {px(pts[i - 1].first), py(pts[i - 1].second)}, {px(pts[i].first), py(pts[i].second)},
                     color, 2, cv::LINE_AA);
        for (const auto& p : pts) draw_marker(img, {px(p.first), py(p.second)}, marker, color);
        // legend entry
        const int ly = top + 12 + int(si) * 30, lx = right + 25;
        cv::line(img, {lx, ly}, {lx + 40, ly}, color, 2, cv::LINE_AA);
        draw_marker(img, {lx + 20, ly}, marker, color);
        cv::putText(img, s.label, {lx + 52, ly + 6}, kFont, 0.55, kBlack, 1, cv::LINE_AA);
    }
    if (!plot.series.empty())
        cv::rectangle(img, {right + 15, top - 6}, {W - 10, top + 12 + int(plot.series.size() - 1) * 30 + 18}, kAxis, 1);

    for (const PlotHighlight& h : plot.highlights) {
        if (h.x <= 0 || h.y <= 0) continue;
        const cv::Point p(px(h.x), py(h.y));
        cv::circle(img, p, 13, kBlack, 2, cv::LINE_AA);
        int bl = 0;
        const cv::Size sz = cv::getTextSize(h.label, kFont, 0.55, 1, &bl);
        // label to the upper right unless that leaves the plot area
        cv::Point t(p.x + 18, p.y - 18);
        if (t.x + sz.width > right - 4) t.x = p.x - 18 - sz.width;
        if (t.y - sz.height < top + 4) t.y = p.y + 18 + sz.height;
        cv::rectangle(img, {t.x - 3, t.y - sz.height - 4}, {t.x + sz.width + 3, t.y + bl}, cv::Scalar(255, 255, 255),
                      cv::FILLED);
        cv::putText(img, h.label, t, kFont, 0.55, kBlack, 1, cv::LINE_AA);
    }

    std::vector<uchar> png;
    if (!cv::imencode(".png", img, png)) tp::fail(path, ": OpenCV could not encode the plot as PNG");
    tp::AtomicFile out(path);
    out.write(png.data(), png.size());
    out.commit();
}

}  // namespace tp_cli

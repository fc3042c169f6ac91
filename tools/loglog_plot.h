// A log-log line plot drawn with OpenCV (axes with decade ticks, one line with markers per series, a legend, a
// title, optional highlighted points), written as PNG. Used by `thinkproprio samplers --plot`.
#pragma once
#include <string>
#include <vector>

namespace tp_cli {

struct PlotSeries {
    std::string label;
    std::vector<double> x, y;  // points with x <= 0 or y <= 0 are left out (they have no place on log axes)
};

struct PlotHighlight {
    double x = 0, y = 0;
    std::string label;  // drawn beside a ring around the point
};

struct LogLogPlot {
    std::string title, x_label, y_label;
    std::vector<PlotSeries> series;
    std::vector<PlotHighlight> highlights;
    int width = 1200, height = 800;
};

// Writes the PNG (through a temporary file, renamed on success). Throws tp::Error naming the file.
void write_loglog_png(const LogLogPlot& plot, const std::string& path);

}  // namespace tp_cli

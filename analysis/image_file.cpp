#include "analysis/image_file.h"

#include <algorithm>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "base/error.h"

namespace tp {

RgbImage load_image(const std::string& path) {
    cv::Mat m = cv::imread(path, cv::IMREAD_COLOR);  // grey -> 3 channels, alpha dropped, BGR order
    if (m.empty()) fail(path, ": cannot read image (missing file or unsupported format)");
    if (m.depth() != CV_8U) fail(path, ": only 8-bit images are supported");
    cv::Mat rgb;
    cv::cvtColor(m, rgb, cv::COLOR_BGR2RGB);
    RgbImage img;
    img.width = rgb.cols;
    img.height = rgb.rows;
    img.rgb.resize(static_cast<size_t>(img.width) * img.height * 3);
    for (int y = 0; y < img.height; ++y)
        std::copy(rgb.ptr<uint8_t>(y), rgb.ptr<uint8_t>(y) + img.width * 3, img.rgb.begin() + static_cast<size_t>(y) * img.width * 3);
    return img;
}

}  // namespace tp

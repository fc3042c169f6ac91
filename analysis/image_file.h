// Image files for the tools and tests: decoding (OpenCV) lives here, above the runtime, so the runtime and the
// shared library take pixels only and need no image codec.
#pragma once
#include <string>

#include "runtime/image.h"

namespace tp {

// Decodes PNG / JPEG / PPM / anything OpenCV reads; grey images become RGB, alpha is dropped. Errors name the path.
RgbImage load_image(const std::string& path);

}  // namespace tp

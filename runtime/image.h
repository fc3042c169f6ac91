// Image input (spec 2): RGB pixels in (decoding image files is analysis/image_file.h, above the runtime: the runtime
// and the shared library need no codec), resize the way FLOWER's torchvision Resize(size, antialias=True) does on a
// uint8 image (separable antialiased bilinear, width pass then height pass, rounded back to uint8), then /255 and the
// CLIP mean / std, giving the 3 x S x S float input of the vision tower.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace tp {

struct RgbImage {
    int width = 0, height = 0;
    std::vector<uint8_t> rgb;  // height x width x 3, RGB order
};

// torchvision-style antialiased bilinear resize of an RGB uint8 image (align_corners = False), result rounded to
// uint8 (round half to even, as torch.round) like torchvision does for uint8 tensors. stride: bytes from one row
// of rgb to the next (0: tightly packed, width * 3), so a sub-image or a padded camera buffer is read in place.
RgbImage resize_antialias(const uint8_t* rgb, int width, int height, int out_width, int out_height, size_t stride = 0);
// The same without the final rounding (height x width x 3 floats in 0..255).
std::vector<float> resize_antialias_f32(const uint8_t* rgb, int width, int height, int out_width, int out_height,
                                        size_t stride = 0);

// Resize to size x size when needed (square inputs only: Florence-2 needs a square grid), /255, CLIP-normalise.
// chw receives 3 * size * size floats. `what` names the input in errors ("static image"). stride as above; one
// smaller than width * 3 is an error.
void prepare_image(const uint8_t* rgb, int width, int height, int size, const std::string& what,
                   std::vector<float>& chw, size_t stride = 0);

}  // namespace tp

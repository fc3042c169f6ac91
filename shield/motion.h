// The motion model: from the robot state and a chunk of relative actions to the tool poses the robot would reach.
// Defaults are CALVIN's (calvin_env Robot.relative_to_absolute): tcp position = proprio[0..2], Euler orientation =
// proprio[3..5]; action row = [dx dy dz da db dc gripper] in [-1, 1], scaled by 0.02 m and 0.05 rad per unit; in
// the world frame the Euler angles are added, as CALVIN does. The converter stores these values in the model's
// metadata (keys "thinkproprio.motion.*"); every field can be overridden. Documented in docs/shield.md.
#pragma once
#include <string>
#include <vector>

#include "shield/geometry.h"

namespace tp {
class GGUFReader;
class GGUFWriter;
}  // namespace tp

namespace tp::shield {

enum class ActionFrame {
    World,  // position += s_t * a[0:3]; Euler angles += s_r * a[3:6] (CALVIN)
    Tool,   // position += R * (s_t * a[0:3]); R = R * Rot(s_r * a[3:6]) (moves in the current tool frame)
};
const char* frame_name(ActionFrame f);  // "world", "tool"
ActionFrame parse_frame(const std::string& s, const std::string& what);

struct MotionParams {
    int position_index[3] = {0, 1, 2};     // proprio indices of the tool position (m)
    int orientation_index[3] = {3, 4, 5};  // proprio indices of its Euler angles (rad); all -1: start at identity
    double translation_scale = 0.02;       // metres per unit of a[0:3]
    double rotation_scale = 0.05;          // radians per unit of a[3:6]
    ActionFrame frame = ActionFrame::World;
    int gripper_action_index = 6;  // action column of the gripper command; -1: none
    int gripper_state_index = 14;  // proprio index of the current gripper command (CALVIN: gripper_action); -1: none

    // Throws tp::Error naming `source` and the field for a negative index (other than "none"), a scale <= 0 or
    // non-finite, or indices that do not fit n_proprio / action_dim (when those are > 0).
    void validate(const std::string& source, int n_proprio = 0, int action_dim = 0) const;
};

// GGUF metadata: the converter writes every field; a model written before the shield existed has none and reads as
// the defaults (*found = false). A present but malformed key is an error naming the file and key.
void write_motion_gguf(GGUFWriter& w, const MotionParams& m);
MotionParams read_motion_gguf(const GGUFReader& r, bool* found = nullptr);

// A motion-model JSON object (docs/shield.md): any subset of position_index, orientation_index (or null),
// translation_scale, rotation_scale, frame, gripper_action_index (or null), gripper_state_index (or null); the rest
// keep `base`. Unknown keys and bad values are errors naming `source` and the key.
MotionParams motion_from_json_text(const std::string& text, const std::string& source, MotionParams base = {});
MotionParams load_motion_json(const std::string& path);

// The start pose and the n_steps poses after each action row. `actions` is n_steps x action_dim, row-major;
// action_dim >= 6. Proprio / action values that are NaN or Inf are errors naming the index.
struct PosePath {
    Pose start;
    std::vector<Pose> poses;
};
PosePath integrate_chunk(const MotionParams& m, const double* proprio, int n_proprio, const float* actions,
                         int n_steps, int action_dim);

}  // namespace tp::shield

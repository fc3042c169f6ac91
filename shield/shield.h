// The safety shield: integrates an action chunk into tool poses (shield/motion.h), checks each pose and the volume
// swept between consecutive poses against the scene's obstacles (libccd MPR) and workspace, and applies a policy
// (report / truncate / stop) to the chunk. Design and guarantees: docs/shield.md.
#pragma once
#include <string>
#include <vector>

#include "shield/collide.h"
#include "shield/motion.h"
#include "shield/scene.h"

namespace tp::shield {

enum class Policy {
    Report,    // actions unchanged, verdict attached
    Truncate,  // steps from the first unsafe one on become zero motion, gripper command held
    Stop,      // every step becomes zero motion, gripper command held
};
const char* policy_name(Policy p);  // "report", "truncate", "stop"
Policy parse_policy(const std::string& s, const std::string& what);

struct ShieldParams {
    MotionParams motion;
    // The tool (gripper) in its own frame: box, capsule (along tool z) or sphere, centred at tool_offset.
    Shape tool = Shape::sphere(0.05);
    Vec3 tool_offset;
    double clearance = 0;     // metres the tool is grown by in every direction (a safety margin)
    bool check_swept = true;  // also check the hull of consecutive placements (catches moves through thin walls)
    Policy policy = Policy::Report;

    void validate(const std::string& source) const;  // tool sizes > 0 and finite, clearance >= 0, motion fields
};

struct StepVerdict {
    Pose pose;                       // after this step's action
    bool collision = false;          // the tool (or its sweep into this pose) meets an obstacle
    bool swept_only = false;         // ... only the sweep does, not the tool at the pose itself
    int obstacle = -1;               // the deepest one met (index into Scene::obstacles)
    int n_obstacles = 0;             // how many are met
    Contact contact;                 // with `obstacle`: at the pose, or of the sweep when swept_only
    bool outside_workspace = false;  // the tool (or its sweep) leaves the workspace box
    double workspace_excess = 0;     // by how much, metres (largest over the six faces)
    bool safe() const { return !collision && !outside_workspace; }
};

struct ChunkVerdict {
    Pose start;
    std::vector<StepVerdict> steps;
    int first_unsafe = -1;  // -1: all safe
    int n_narrow_phase = 0;  // obstacle tests that got past the bounding boxes to MPR (for the benchmark)
    bool safe() const { return first_unsafe < 0; }
};

// The margin (besides clearance) by which the hull of the tool placed at two poses is grown so that it holds the
// tool at every pose between them, taking the move as a linear translation of the TCP plus a turn about a fixed
// axis: |x| theta^2 / 8 for the farthest core point x of the tool from the TCP (see shield.cpp).
double sweep_margin(const ShieldParams& p, const Pose& from, const Pose& to);

// Checks one chunk (n_steps x action_dim, row-major). Errors (NaN, indices out of range) throw tp::Error.
ChunkVerdict check_chunk(const Scene& scene, const ShieldParams& p, const double* proprio, int n_proprio,
                         const float* actions, int n_steps, int action_dim);

// The chunk to execute under p.policy: report returns it unchanged; truncate / stop set columns 0-5 of the affected
// steps to 0 and hold the gripper command (that of the last kept step, else proprio[gripper_state_index], else the
// first step's own command when the model has no gripper state).
std::vector<float> apply_policy(const ChunkVerdict& v, const ShieldParams& p, const double* proprio, int n_proprio,
                                const float* actions, int n_steps, int action_dim);

}  // namespace tp::shield

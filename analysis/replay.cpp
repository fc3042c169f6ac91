#include "analysis/replay.h"

#include <algorithm>

#include "base/error.h"

namespace tp {

void replay_episode(const Model& m, const std::string& model_name, const Episode& ep, const ReplayOptions& opt,
                    const std::vector<int>& steps,
                    const std::function<void(const StepIdentity&, const PolicyResult&)>& on_step) {
    PolicyState state(m, opt.threads);
    PolicyResult r;
    for (int k : steps) {
        const EpisodeFrame frame = load_episode_frame(ep, k);
        const Observation obs = episode_observation(ep, k, frame, m, opt.seed_base);
        try {
            policy_predict(m, state, obs, opt.policy, r);
        } catch (const Error& e) {
            fail(ep.dir, ": step ", k, ": ", e.what());
        }
        StepIdentity id;
        id.episode = ep.name;
        id.model = model_name;
        id.step = k;
        id.n_steps = ep.n_steps();
        id.seed = obs.seed;
        id.instruction = obs.instruction;
        id.n_visual_tokens = r.n_visual_tokens;
        id.image_size = opt.policy.image_size > 0 ? opt.policy.image_size : m.config().image_size;
        on_step(id, r);
    }
}

StepRecord step_record(const StepIdentity& id, const PolicyResult& r) {
    StepRecord s;
    s.id = id;
    s.sampler = r.sampler;
    s.kept_lang = r.kept_lang;
    s.kept_prop = r.kept_prop;
    s.kept = r.kept;
    std::sort(s.kept_lang.begin(), s.kept_lang.end());
    std::sort(s.kept_prop.begin(), s.kept_prop.end());
    std::sort(s.kept.begin(), s.kept.end());
    return s;
}

}  // namespace tp

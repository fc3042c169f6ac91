// The C API beyond predict: version and system info, model queries and metadata (snprintf convention), status codes
// per kind of bad model file, image row strides, the result queries, the abort callback, and the header's thread
// contract (two contexts on one model from two threads give the one-at-a-time results bitwise; errors stay per
// thread; the log callback sees every error once).
#include <atomic>
#include <cmath>
#include <cstring>
#include <fstream>
#include <mutex>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "formats/gguf.h"
#include "kernels/kernels.h"
#include "runtime/model.h"
#include "tests/test_util.h"
#include "thinkproprio.h"

namespace {

struct Fixture {
    std::string dir, gguf;
};

// The synthetic tiny model at f32 (as policy_test's).
const Fixture& fixture() {
    static Fixture f = [] {
        Fixture x;
        x.dir = tp_test::temp_dir("capi");
        const std::string ck = x.dir + "/tiny.safetensors";
        x.gguf = x.dir + "/tiny.gguf";
        auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 11 --out '" + ck + "'");
        if (r.exit_code != 0) throw std::runtime_error("synth failed: " + r.err);
        r = tp_test::run(tp_test::cli() + " convert '" + ck + "' --out '" + x.gguf + "' --type f32 --embed-type f32 " +
                         "--quiet --tokenizer '" + tp_test::source_dir() + "/tests/data/florence2/tokenizer.json'");
        if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        return x;
    }();
    return f;
}

std::vector<uint8_t> pattern(int w, int h, int seed) {
    std::vector<uint8_t> img(static_cast<size_t>(w) * h * 3);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            for (int c = 0; c < 3; ++c)
                img[(static_cast<size_t>(y) * w + x) * 3 + c] =
                    static_cast<uint8_t>(128 + 100 * std::sin(0.05 * (x + 3 * c + seed) * (1 + seed % 3)) * std::cos(0.07 * y));
    return img;
}

struct Obs {
    std::vector<uint8_t> a, b;
    std::vector<double> q;  // (vector buffers survive a move, so o's pointers stay valid)
    tp_observation o{};
};

Obs make_obs(int size, int seed) {
    Obs x;
    x.a = pattern(size, size, seed);
    x.b = pattern(size, size, seed + 1);
    x.q.assign(15, 0.0);
    for (int i = 0; i < 15; ++i) x.q[i] = 0.3 * std::sin(seed + i);
    x.o.static_view = {x.a.data(), size, size, 3, 0};
    x.o.gripper_view = {x.b.data(), size, size, 3, 0};
    x.o.instruction = seed % 2 ? "push the red block to the left" : "open the drawer";
    x.o.proprio = x.q.data();
    x.o.n_proprio = 15;
    x.o.seed = static_cast<uint64_t>(seed);
    return x;
}

struct Handles {
    tp_model* model = nullptr;
    tp_context* ctx = nullptr;
    explicit Handles(tp_context_params cp = tp_context_default_params()) {
        EXPECT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &model), TP_OK) << tp_last_error(nullptr);
        EXPECT_EQ(tp_context_new(model, cp, &ctx), TP_OK) << tp_last_error(nullptr);
    }
    ~Handles() {
        tp_context_free(ctx);
        tp_model_free(model);
    }
};

std::vector<float> predict(tp_context* ctx, Obs& x, tp_status want = TP_OK) {
    std::vector<float> a(70, NAN);
    EXPECT_EQ(tp_predict(ctx, &x.o, a.data(), a.size()), want) << tp_last_error(ctx);
    return a;
}

std::string error_of(tp_status s, const std::string& path) {
    tp_model* m = nullptr;
    EXPECT_EQ(tp_model_load(path.c_str(), tp_model_default_params(), &m), s) << path << ": " << tp_last_error(nullptr);
    EXPECT_EQ(m, nullptr);
    const std::string e = tp_last_error(nullptr);
    EXPECT_NE(e.find(path), std::string::npos) << e;
    return e;
}

std::string read_bytes(const std::string& p) { return tp_test::read_file(p); }

}  // namespace

TEST(CApiInfo, VersionIsTheProjectsAndSystemInfoNamesTheIsa) {
    const std::string cmake = tp_test::read_file(tp_test::source_dir() + "/CMakeLists.txt");
    std::smatch m;
    ASSERT_TRUE(std::regex_search(cmake, m, std::regex(R"(project\(thinkproprio VERSION ([0-9.]+))")));
    EXPECT_EQ(std::string(tp_version()), m[1].str());
    const std::string info = tp_system_info();
    EXPECT_NE(info.find(std::string("isa=") + tp::isa_name(tp::active_isa()) + " "), std::string::npos) << info;
    EXPECT_NE(info.find("cpu=" + tp::cpu_features().describe()), std::string::npos) << info;
    EXPECT_NE(info.find("hardware_threads=" + std::to_string(std::thread::hardware_concurrency())), std::string::npos) << info;
    for (int s = 0; s <= 9; ++s) EXPECT_STRNE(tp_status_string(static_cast<tp_status>(s)), "unknown status") << s;
}

TEST(CApiModel, SizesAndMetadataInTheSnprintfConvention) {
    Handles h;
    auto ref = tp::Model::load(fixture().gguf);
    EXPECT_EQ(tp_model_vocab_size(h.model), static_cast<int>(ref->tokenizer().vocab_size()));
    EXPECT_GT(tp_model_vocab_size(h.model), 50000);
    EXPECT_EQ(tp_model_image_size(h.model), 224);
    // capacity = what a predict reports as visual tokens at the model's size
    Obs x = make_obs(224, 1);
    predict(h.ctx, x);
    tp_result r{};
    ASSERT_EQ(tp_last_result(h.ctx, 0, &r), TP_OK);
    EXPECT_EQ(tp_model_max_kept_tokens(h.model), r.n_visual_tokens);

    const auto& kv = ref->gguf().metadata();
    ASSERT_EQ(tp_model_meta_count(h.model), static_cast<int>(kv.size()));
    char small[4];
    int n = tp_model_meta_string(h.model, "general.architecture", small, sizeof small);
    EXPECT_EQ(n, 12);
    EXPECT_STREQ(small, "thi");  // truncated, NUL-terminated
    EXPECT_EQ(tp_model_meta_string(h.model, "general.architecture", nullptr, 0), 12);
    EXPECT_EQ(tp_model_meta_string(h.model, "no.such.key", small, sizeof small), -1);
    EXPECT_EQ(tp_model_meta_key(h.model, -1, small, sizeof small), -1);
    EXPECT_EQ(tp_model_meta_key(h.model, static_cast<int>(kv.size()), small, sizeof small), -1);
    int floats = 0, arrays = 0;
    for (int i = 0; i < static_cast<int>(kv.size()); ++i) {
        const int len = tp_model_meta_key(h.model, i, nullptr, 0);
        std::string key(len, '\0');
        ASSERT_EQ(tp_model_meta_key(h.model, i, &key[0], len + 1), len);
        EXPECT_EQ(key, kv[i].first);
        const tp::GGUFValue& v = kv[i].second;
        const int vlen = tp_model_meta_string(h.model, key.c_str(), nullptr, 0);
        ASSERT_GE(vlen, 0) << key;
        std::string val(vlen, '\0');
        tp_model_meta_string(h.model, key.c_str(), &val[0], vlen + 1);
        if (v.type == tp::GGUFType::STRING) {
            EXPECT_EQ(val, v.s) << key;
        }
        if (v.type == tp::GGUFType::FLOAT32 || v.type == tp::GGUFType::FLOAT64) {
            EXPECT_EQ(std::strtod(val.c_str(), nullptr), v.f) << key << " = " << val;  // reads back exactly
            ++floats;
        }
        if (v.type == tp::GGUFType::UINT32) {
            EXPECT_EQ(val, std::to_string(v.u)) << key;
        }
        if (v.type == tp::GGUFType::ARRAY) {
            EXPECT_EQ(val.front(), '[') << key;
            EXPECT_EQ(val.back(), ']') << key;
            ++arrays;
        }
    }
    EXPECT_GT(floats, 0);
    EXPECT_GT(arrays, 0);
    EXPECT_EQ(tp_model_meta_string(nullptr, "general.architecture", nullptr, 0), -1);
}

TEST(CApiModel, StatusCodesTellTheKindOfBadFile) {
    const std::string dir = tp_test::temp_dir("capi-bad");
    error_of(TP_ERR_FILE_NOT_FOUND, dir + "/missing.gguf");
    tp_test::write_file(dir + "/text.gguf", "this is a text file, not a model\n");
    EXPECT_NE(error_of(TP_ERR_NOT_A_MODEL, dir + "/text.gguf").find("not a GGUF file"), std::string::npos);
    {
        tp::GGUFWriter w;
        w.set("general.architecture", tp::GGUFValue::str("llama"));
        w.write(dir + "/llama.gguf");
    }
    EXPECT_NE(error_of(TP_ERR_NOT_A_MODEL, dir + "/llama.gguf").find("general.architecture"), std::string::npos);
    {
        tp::GGUFWriter w;  // ours, but without the configuration: inconsistent
        w.set("general.architecture", tp::GGUFValue::str("thinkproprio"));
        w.write(dir + "/empty.gguf");
    }
    error_of(TP_ERR_MODEL, dir + "/empty.gguf");

    const std::string good = read_bytes(fixture().gguf);
    std::string v2 = good;
    v2[4] = 2;  // GGUF version 2
    tp_test::write_file(dir + "/v2.gguf", v2);
    EXPECT_NE(error_of(TP_ERR_UNSUPPORTED, dir + "/v2.gguf").find("version 2"), std::string::npos);

    // an unknown tensor type: the first tensor's info record is name (u64 length + bytes), n_dims (u32), dims
    // (u64 each), type (u32)
    tp::GGUFReader r(fixture().gguf);
    const tp::GGUFTensorInfo& t0 = r.tensors().front();
    std::string rec(8, '\0');
    const uint64_t len = t0.name.size();
    std::memcpy(&rec[0], &len, 8);
    rec += t0.name;
    const size_t at = good.rfind(rec);  // the tensor infos follow the metadata, which may name tensors too
    ASSERT_NE(at, std::string::npos);
    std::string bad_type = good;
    const uint32_t type99 = 99;
    std::memcpy(&bad_type[at + rec.size() + 4 + 8 * t0.dims.size()], &type99, 4);
    tp_test::write_file(dir + "/type99.gguf", bad_type);
    EXPECT_NE(error_of(TP_ERR_UNSUPPORTED, dir + "/type99.gguf").find(t0.name), std::string::npos);

    tp_test::write_file(dir + "/truncated.gguf", good.substr(0, good.size() / 2));
    EXPECT_NE(error_of(TP_ERR_CORRUPT, dir + "/truncated.gguf").find("do not fit in the file"), std::string::npos);
    tp_test::write_file(dir + "/header-only.gguf", good.substr(0, 30));
    EXPECT_NE(error_of(TP_ERR_CORRUPT, dir + "/header-only.gguf").find("more than the remaining"), std::string::npos);
}

TEST(CApiPredict, RowStrideReadsSubImagesAndPaddedBuffersInPlace) {
    Handles h;
    for (int size : {224, 200}) {  // 200: through the resize
        Obs x = make_obs(size, 3);
        const std::vector<float> want = predict(h.ctx, x);
        // the same pixels inside a larger, padded buffer: rows of (size + 5) pixels + 3 bytes, the image at (2, 4)
        const size_t stride = static_cast<size_t>(size + 5) * 3 + 3;
        std::vector<uint8_t> big_a(stride * (size + 9), 7), big_b(stride * (size + 9), 9);
        for (int y = 0; y < size; ++y) {
            std::memcpy(&big_a[(y + 4) * stride + 2 * 3], &x.a[static_cast<size_t>(y) * size * 3], size * 3);
            std::memcpy(&big_b[(y + 4) * stride + 2 * 3], &x.b[static_cast<size_t>(y) * size * 3], size * 3);
        }
        Obs s = x;
        s.o.static_view = {&big_a[4 * stride + 6], size, size, 3, stride};
        s.o.gripper_view = {&big_b[4 * stride + 6], size, size, 3, stride};
        EXPECT_EQ(predict(h.ctx, s), want) << size;
        Obs p = x;
        p.o.static_view.stride = static_cast<size_t>(size) * 3;  // explicit packed stride == 0
        EXPECT_EQ(predict(h.ctx, p), want) << size;
        p.o.gripper_view.stride = static_cast<size_t>(size) * 3 - 1;
        predict(h.ctx, p, TP_ERR_INPUT);
        EXPECT_NE(std::string(tp_last_error(h.ctx)).find("gripper_view: stride"), std::string::npos) << tp_last_error(h.ctx);
    }
}

TEST(CApiPredict, ResultQueriesPerObservationOfABatch) {
    Handles h;
    tp_result r{};
    int n = -1;
    EXPECT_EQ(tp_last_result(h.ctx, 0, &r), TP_ERR_INVALID_ARGUMENT);  // nothing predicted yet
    EXPECT_EQ(tp_last_kept_tokens(h.ctx, nullptr, 0, &n), TP_ERR_INVALID_ARGUMENT);
    Obs x0 = make_obs(224, 4), x1 = make_obs(224, 5);
    const std::vector<float> a0 = predict(h.ctx, x0);
    std::vector<int> kept0(100);
    ASSERT_EQ(tp_last_kept_tokens(h.ctx, kept0.data(), 100, &n), TP_OK);
    kept0.resize(n);
    const std::vector<float> a1 = predict(h.ctx, x1);

    tp_observation both[2] = {x0.o, x1.o};
    std::vector<float> a(140);
    ASSERT_EQ(tp_predict_batch(h.ctx, both, 2, a.data(), a.size()), TP_OK) << tp_last_error(h.ctx);
    EXPECT_EQ(std::vector<float>(a.begin(), a.begin() + 70), a0);
    EXPECT_EQ(std::vector<float>(a.begin() + 70, a.end()), a1);
    for (int i = 0; i < 2; ++i) {
        ASSERT_EQ(tp_last_result(h.ctx, i, &r), TP_OK);
        EXPECT_EQ(r.n_visual_tokens, 100);
        EXPECT_EQ(r.nfe, 4);  // the tiny model's Euler steps
        EXPECT_EQ(r.n_kept, r.n_kept_instruction_only + r.n_kept_proprio_only + r.n_kept_both);
        EXPECT_GT(r.n_encoder_tokens, r.n_kept);
        EXPECT_GT(r.ms_total, 0.0);
        EXPECT_GE(r.ms_total, r.ms_vision + r.ms_encoder + r.ms_action);
        std::vector<int> u(100), l(100), p(100), tok(100), pid(100);
        int nu, nl, np, nt, npid;
        ASSERT_EQ(tp_last_indices(h.ctx, i, TP_INDICES_KEPT, u.data(), 100, &nu), TP_OK);
        ASSERT_EQ(tp_last_indices(h.ctx, i, TP_INDICES_KEPT_INSTRUCTION, l.data(), 100, &nl), TP_OK);
        ASSERT_EQ(tp_last_indices(h.ctx, i, TP_INDICES_KEPT_PROPRIO, p.data(), 100, &np), TP_OK);
        ASSERT_EQ(tp_last_indices(h.ctx, i, TP_INDICES_PROMPT_TOKENS, tok.data(), 100, &nt), TP_OK);
        ASSERT_EQ(tp_last_indices(h.ctx, i, TP_INDICES_PROPRIO_TOKENS, pid.data(), 100, &npid), TP_OK);
        EXPECT_EQ(nu, r.n_kept);
        EXPECT_EQ(nl, r.n_kept_instruction_only + r.n_kept_both);
        EXPECT_EQ(np, r.n_kept_proprio_only + r.n_kept_both);
        EXPECT_EQ(npid, 15);
        EXPECT_EQ(r.n_encoder_tokens, nu + 2 + npid + nt);  // kept, context token, flow token, proprio, prompt
        if (i == 0) {
            EXPECT_EQ(std::vector<int>(u.begin(), u.begin() + nu), kept0);
        }
        std::vector<float> pre(70);
        ASSERT_EQ(tp_last_actions_preclamp(h.ctx, i, pre.data(), 70), TP_OK);
        for (int k = 0; k < 70; ++k) EXPECT_EQ(std::fmin(1.0f, std::fmax(-1.0f, pre[k])), a[i * 70 + k]);
        EXPECT_EQ(tp_last_actions_preclamp(h.ctx, i, pre.data(), 69), TP_ERR_INVALID_ARGUMENT);
    }
    EXPECT_EQ(tp_last_result(h.ctx, 2, &r), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(tp_last_result(h.ctx, -1, &r), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(tp_last_indices(h.ctx, 0, static_cast<tp_index_list>(9), nullptr, 0, &n), TP_ERR_INVALID_ARGUMENT);
    // a small buffer gets the first indices and the full count
    int two[2];
    ASSERT_EQ(tp_last_indices(h.ctx, 1, TP_INDICES_PROMPT_TOKENS, two, 2, &n), TP_OK);
    EXPECT_GT(n, 2);
    // a failed predict leaves nothing to query; the error names the observation
    both[1].proprio = nullptr;
    EXPECT_EQ(tp_predict_batch(h.ctx, both, 2, a.data(), a.size()), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(h.ctx)).find("observation 1: proprio"), std::string::npos) << tp_last_error(h.ctx);
    EXPECT_EQ(tp_last_result(h.ctx, 0, &r), TP_ERR_INVALID_ARGUMENT);
}

// Regression: tp_last_kept_tokens (and the other queries) returned TP_ERR_INVALID_ARGUMENT without setting the
// error text, so tp_last_error showed the previous call's message. Every refusal now names the call and why.
TEST(CApiPredict, EveryQueryRefusalSetsItsOwnErrorText) {
    Handles h;
    Obs x = make_obs(224, 4);
    x.o.n_proprio = 3;  // a failed predict: its text must not stay behind as the queries' text
    predict(h.ctx, x, TP_ERR_INPUT);
    const std::string predict_error = tp_last_error(h.ctx);
    tp_result r{};
    int n = 0, idx[4];
    float pre[70];
    tp_sampler_stats ss{};
    auto expect_text = [&](tp_status s, const std::vector<std::string>& needles) {
        EXPECT_EQ(s, TP_ERR_INVALID_ARGUMENT);
        const std::string e = tp_last_error(h.ctx);
        EXPECT_NE(e, predict_error);
        for (const std::string& k : needles) EXPECT_NE(e.find(k), std::string::npos) << "'" << k << "' in: " << e;
    };
    expect_text(tp_last_kept_tokens(h.ctx, idx, 4, &n), {"tp_last_kept_tokens", "no successful predict"});
    expect_text(tp_last_result(h.ctx, 0, &r), {"tp_last_result", "no successful predict"});
    expect_text(tp_last_indices(h.ctx, 0, TP_INDICES_KEPT, idx, 4, &n), {"tp_last_indices", "no successful"});
    expect_text(tp_last_actions_preclamp(h.ctx, 0, pre, 70), {"tp_last_actions_preclamp", "no successful"});
    expect_text(tp_last_sampler_stats(h.ctx, &ss), {"tp_last_sampler_stats", "no successful"});
    x.o.n_proprio = 15;
    predict(h.ctx, x);
    EXPECT_STREQ(tp_last_error(h.ctx), "");
    expect_text(tp_last_kept_tokens(h.ctx, nullptr, 4, &n), {"tp_last_kept_tokens", "indices is NULL", "capacity is 4"});
    expect_text(tp_last_kept_tokens(h.ctx, idx, -1, &n), {"capacity is -1"});
    expect_text(tp_last_kept_tokens(h.ctx, idx, 4, nullptr), {"n is NULL"});
    expect_text(tp_last_result(h.ctx, 1, &r), {"tp_last_result", "observation 1 is out of range", "had 1"});
    expect_text(tp_last_result(h.ctx, 0, nullptr), {"tp_last_result", "result is NULL"});
    expect_text(tp_last_indices(h.ctx, 0, static_cast<tp_index_list>(9), idx, 4, &n), {"which is 9"});
    expect_text(tp_last_actions_preclamp(h.ctx, 0, pre, 69), {"n_actions is 69, expected 70"});
    expect_text(tp_last_actions_preclamp(h.ctx, 0, nullptr, 70), {"actions is NULL"});
    expect_text(tp_last_sampler_stats(h.ctx, nullptr), {"stats is NULL"});
    EXPECT_EQ(tp_last_kept_tokens(nullptr, idx, 4, &n), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("tp_last_kept_tokens: context is NULL"), std::string::npos);
    EXPECT_EQ(tp_last_kept_tokens(h.ctx, idx, 4, &n), TP_OK);  // the context still answers
}

namespace {
struct AbortAt {
    std::atomic<int> calls{0};
    int at = -1;  // abort on this call (1-based); -1: never
};
int abort_at(void* p) {
    auto* a = static_cast<AbortAt*>(p);
    return ++a->calls == a->at;
}
}  // namespace

TEST(CApiPredict, AbortCallbackStopsBetweenStagesAndFlowStepsAndLeavesTheContextUsable) {
    Obs x = make_obs(224, 6);
    std::vector<float> want;
    {
        Handles h;
        want = predict(h.ctx, x);
    }
    AbortAt a;
    tp_context_params cp = tp_context_default_params();
    cp.abort_callback = abort_at;
    cp.abort_callback_data = &a;
    Handles h(cp);
    EXPECT_EQ(predict(h.ctx, x), want);
    const int checks = a.calls;
    EXPECT_EQ(checks, 3 + 4);  // after vision, selector, encoder; before each of the 4 velocity evaluations
    for (int at = 1; at <= checks; ++at) {
        a.calls = 0;
        a.at = at;
        predict(h.ctx, x, TP_ERR_ABORTED);
        EXPECT_EQ(a.calls, at);
        EXPECT_NE(std::string(tp_last_error(h.ctx)).find("aborted"), std::string::npos);
        tp_result r{};
        EXPECT_EQ(tp_last_result(h.ctx, 0, &r), TP_ERR_INVALID_ARGUMENT);
        a.at = -1;
        EXPECT_EQ(predict(h.ctx, x), want) << "after an abort at check " << at;
    }
}

namespace {
std::mutex g_log_mutex;
std::vector<std::string> g_log;
void collect_log(int level, const char* msg, void* user) {
    std::lock_guard<std::mutex> lock(g_log_mutex);
    if (level == 2) g_log.push_back(msg);
    ++*static_cast<int*>(user);
}
}  // namespace

TEST(CApiThreads, TwoContextsOnOneModelMatchSerialAndErrorsStayPerThread) {
    tp_model* model = nullptr;
    ASSERT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &model), TP_OK);
    std::vector<Obs> obs;
    for (int i = 0; i < 6; ++i) obs.push_back(make_obs(i % 2 ? 200 : 224, 10 + i));
    std::vector<std::vector<float>> serial(6, std::vector<float>(70));
    {
        tp_context* c = nullptr;
        ASSERT_EQ(tp_context_new(model, tp_context_default_params(), &c), TP_OK);
        for (int i = 0; i < 6; ++i) ASSERT_EQ(tp_predict(c, &obs[i].o, serial[i].data(), 70), TP_OK);
        tp_context_free(c);
    }
    int log_calls = 0;
    tp_set_log_callback(collect_log, &log_calls);
    std::vector<std::vector<float>> got(6, std::vector<float>(70));
    std::string thread_error[2];
    auto worker = [&](int t) {
        tp_context_params cp = tp_context_default_params();
        cp.n_threads = 1 + t;  // 1 and 2 threads: the results do not depend on it
        tp_context* c = nullptr;
        if (tp_context_new(model, cp, &c) != TP_OK) return;
        for (int round = 0; round < 2; ++round)
            for (int i = t; i < 6; i += 2) {
                tp_predict(c, &obs[i].o, got[i].data(), 70);
                if (t == 1) {  // thread 1 makes thread errors; thread 0's must not see them
                    tp_model* m = nullptr;
                    tp_model_load("/nonexistent/from-thread-1.gguf", tp_model_default_params(), &m);
                }
            }
        thread_error[t] = tp_last_error(nullptr);
        tp_context_free(c);
    };
    std::thread t0(worker, 0), t1(worker, 1);
    t0.join();
    t1.join();
    tp_set_log_callback(nullptr, nullptr);
    for (int i = 0; i < 6; ++i) EXPECT_EQ(got[i], serial[i]) << "observation " << i;
    EXPECT_EQ(thread_error[0], "");
    EXPECT_NE(thread_error[1].find("/nonexistent/from-thread-1.gguf"), std::string::npos) << thread_error[1];
    EXPECT_EQ(g_log.size(), 6u);  // each failed load logged once, as an error
    for (const auto& m : g_log) EXPECT_NE(m.find("from-thread-1"), std::string::npos) << m;
    EXPECT_EQ(log_calls, 6);
    tp_model_free(model);
}

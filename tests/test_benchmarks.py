"""Functions of the diagnostic scripts in benchmarks/."""

import json
import cv2
import numpy as np
import pytest
import torch
from helpers import SMALL

import apple_envs  # noqa: F401
from benchmarks import (
    constant_prediction,
    information_check,
    init_statistics,
    learning_rate_budget,
    predictor_probe,
    random_control_updates,
    touch_rate,
    touch_statistics,
)
from sb3_apple import AppleSAC
from sb3_apple.common.schedules import summed_learning_rate


@pytest.mark.slow  # trains 240 steps first
def test_predictor_probe_steps_only_the_predictor_and_never_on_the_held_out_episodes():
    """benchmarks/predictor_probe.py: the critics and the actor head stay as saved, the prediction head moves, the
    held-out (newest) episodes are scored but never sampled for an update."""
    model = AppleSAC("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    model.learn(240)
    buffer = model.replay_buffer
    held_out = buffer.newest_finished_slots(4)
    assert len(held_out) == 4 and buffer.num_episodes > 8
    fetched, fetch = [], buffer.episodes
    buffer.episodes = lambda slots: (fetched.append(slots.clone()), fetch(slots))[1]
    frozen = [*model.policy.critics.parameters(), *model.policy.actor_head.parameters()]
    frozen_before = [p.detach().clone() for p in frozen]
    head_before = [p.detach().clone() for p in model.policy.prediction_head.parameters()]

    rows = predictor_probe.probe(model, updates=6, eval_every=3, learning_rate=1e-3, holdout=4)

    assert [row["update"] for row in rows] == [0, 3, 6]
    assert rows[-1]["summed_learning_rate"] == pytest.approx(6e-3)
    assert all(0 < row["correct_label_prob_final"] < 1 and row["loss_avg"] > 0 for row in rows)
    assert all(torch.equal(a, b) for a, b in zip(frozen_before, frozen, strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(head_before, model.policy.prediction_head.parameters(), strict=True))
    assert torch.equal(fetched[0], held_out)  # the scored set ...
    trained_on = torch.cat(fetched[1:])
    assert len(trained_on) == 6 * model.batch_size and not torch.isin(trained_on, held_out).any()  # ... never trained on


@pytest.mark.slow
def test_the_learning_rate_budget_sums_a_runs_logged_rates_as_its_preset_projects_them(tmp_path):
    """benchmarks/learning_rate_budget.py: a run logged at a constant rate and UTD (two starts, as a resumed run
    writes them) sums to rate x UTD x steps; a preset reaches a summed rate where its own sum says it does."""
    from torch.utils.tensorboard import SummaryWriter

    for start, stop in ((0, 6), (6, 11)):
        writer = SummaryWriter(str(tmp_path / "tb" / f"start_{start}"))
        for step in range(start, stop):
            writer.add_scalar("train/learning_rate_actor", 2e-4, 10_000 * step)
            writer.add_scalar("train/utd", 0.5, 10_000 * step)
        writer.close()
    rows = learning_rate_budget.measured_budget(tmp_path, every=25_000)
    assert [step for step, _, _ in rows] == [25_000, 50_000, 75_000, 100_000]
    for step, updates, summed in rows:
        assert updates == pytest.approx(0.5 * step) and summed == pytest.approx(1e-4 * step)
    with pytest.raises(SystemExit, match="no train/learning_rate_actor"):
        learning_rate_budget.measured_budget(tmp_path / "empty", every=25_000)

    preset = learning_rate_budget.method_preset("rand_act", has_vision=True)
    assert preset.lr_schedule == "constant"  # APPLE-RND runs CrossQ's released configuration
    reached = learning_rate_budget.step_reaching(preset, 20.0, 5_000_000)
    assert summed_learning_rate(preset, reached - 500, 5_000_000) < 20.0 <= summed_learning_rate(preset, reached, 5_000_000)
    assert learning_rate_budget.step_reaching(preset, 1e9, 5_000_000) is None


def test_a_fixed_grid_of_touches_carries_the_class():
    """Information check: 1-nearest-neighbour on the images of 25 touches beats chance (0.1) by a wide margin."""
    accuracy = information_check.touch_grid_accuracy(train_objects=400)
    print(f"1-NN accuracy on the test digits: {accuracy:.3f}")
    assert accuracy > 0.4, accuracy


def test_touch_rate_counts_the_steps_whose_image_shows_contact():
    """benchmarks/touch_rate.py: random touches reach the digit on some steps; a policy that drives the sensor into
    a corner of the plate touches less and stands at the edge; an env without a tactile sensor is named."""

    class Corner:  # a model that always moves the sensor to +x, +y
        def predict(self, observation, state, episode_start, deterministic=False):
            count = len(episode_start)
            return {"action": np.tile(np.float32([1, 1, 0]), (count, 1)),
                    "prediction": np.zeros((count, 10), np.float32)}, None

    random = touch_rate.touch_rates("TactileMNIST-test-v0", None, episodes=16, num_envs=8)
    corner = touch_rate.touch_rates("TactileMNIST-test-v0", Corner(), episodes=16, num_envs=8)
    assert 0.2 < random.rates[0] < 0.9 and np.all(np.diff(random.rates) <= 0)  # fewer touches at higher thresholds
    assert corner.rates[0] < random.rates[0] - 0.2, (corner.rates, random.rates)
    # the corner model stands at the edge after its first few moves; random touches do now and then
    assert corner.at_edge > 0.7 and random.at_edge < corner.at_edge - 0.4, (corner.at_edge, random.at_edge)
    assert random.actions.shape == corner.actions.shape and random.actions.shape[1] == 3
    # zero logits cost ln 10 on every step, touching or not
    np.testing.assert_allclose([random.loss_touching, random.loss_not_touching], np.log(10), rtol=1e-5)
    # the corner model's predictions with random actions: its touches are random ones, its loss still its own
    mixed = touch_rate.touch_rates("TactileMNIST-test-v0", Corner(), episodes=16, num_envs=8, random_actions=True)
    np.testing.assert_array_equal(mixed.rates, random.rates)
    np.testing.assert_array_equal(mixed.actions, random.actions)
    assert mixed.at_edge == random.at_edge
    with pytest.raises(SystemExit, match="CircleSquare-v0 has no tactile sensor"):
        touch_rate.touch_rates("CircleSquare-v0", None, episodes=1)


def test_constant_prediction_replays_the_episodes_that_an_evaluation_with_the_same_seed_draws():
    """benchmarks/constant_prediction.py: its zero prediction scores what an evaluation of a model that predicts
    zeros scores with the same seed, another seed draws other digits, and the median target is no worse."""
    from sb3_apple.common.evaluation import evaluate_active_perception
    from sb3_apple.common.vec_env import make_active_perception_vec_env

    class Zeros:  # a model that touches at random and predicts the training digits' mean volume
        device = torch.device("cpu")

        def predict(self, observation, state, episode_start, deterministic=False):
            count = len(episode_start)
            actions = np.random.default_rng().uniform(-1, 1, (count, 3)).astype(np.float32)
            return {"action": actions, "prediction": np.zeros((count, 1), np.float32)}, None

    env = make_active_perception_vec_env("TactileMNISTVolume-test-v0", 4, {"max_objects": 40})
    zero, targets = constant_prediction.constant_prediction_metrics(env, seed=7, episodes=12)
    evaluated = evaluate_active_perception(Zeros(), env, 12, seed=7)
    np.testing.assert_allclose(zero["error_final"], evaluated["error_final"], rtol=1e-6)
    assert targets.shape == (12, 1)
    _, other_targets = constant_prediction.constant_prediction_metrics(env, seed=8, episodes=12)
    assert not np.array_equal(targets, other_targets)
    median, median_targets = constant_prediction.constant_prediction_metrics(env, 7, 12, np.median(targets, axis=0))
    np.testing.assert_array_equal(median_targets, targets)
    assert median["error_final"] <= zero["error_final"] + 1e-6


def test_touch_statistics_read_a_synthetic_tactile_mnist_gif_and_our_env(tmp_path):
    """benchmarks/touch_statistics.py on frames laid out as tactile-mnist's GIFs, with a known digit and touches."""
    import imageio.v3 as iio
    from matplotlib import colormaps

    viridis = (colormaps["viridis"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)
    corners = np.array([(42, 243), (245, 458), (491, 243), (277, 128)], np.float32)
    plate_from_image = cv2.getPerspectiveTransform(corners, np.array([(-6, -6), (6, -6), (6, 6), (-6, 6)], np.float32))
    # A 4 x 2 cm digit centred at (1, -2) cm on the plate, drawn through the inverse homography.
    digit = np.array([(-1, -3), (3, -3), (3, -1), (-1, -1)], np.float32)
    digit_in_image = cv2.perspectiveTransform(digit[None], np.linalg.inv(plate_from_image))[0]
    frames = np.full((touch_statistics.FRAMES_PER_EPISODE, 480, 640, 3), 255, np.uint8)
    for k, frame in enumerate(frames):
        cv2.fillConvexPoly(frame, corners.astype(np.int32), (30, 60, 150))
        cv2.fillConvexPoly(frame, np.round(digit_in_image).astype(np.int32), (160, 20, 40))
        top, bottom, left, right = touch_statistics.TACTILE_MNIST_INSET
        frame[top:bottom, left:right] = viridis[0]  # the flat plate, pressed fully: no touch
        if k % 2:  # a touch: the left half of the pad in full contact, the rest not touched
            frame[top:bottom, left:right] = viridis[255]
            frame[top:bottom, left:(left + right) // 2] = viridis[0]
    path = tmp_path / "episode.gif"
    iio.imwrite(path, frames, loop=0)
    episodes, digits = touch_statistics.read_gif(path)
    rows = touch_statistics.Reading.of(episodes).rows()
    assert rows["touch rate"][0] == pytest.approx(8 / 17)
    assert rows["contact | touch"][0] == pytest.approx(0.5, abs=0.02)
    assert rows["fully pressed | touch"][0] == pytest.approx(0.5, abs=0.02)
    np.testing.assert_allclose(digits[0], [4.0, 2.0, 1.0, 2.0], atol=0.15)  # sides and |centre| in cm
    # our env, read the same way: every step's image, and digits of the sizes DigitStyle draws
    ours, our_digits = touch_statistics.read_env("apple_envs/TactileMNIST-test-v0", 4, 2, 0, {"max_objects": 20})
    assert len(ours) == 4 and all(episode.shape[0] == touch_statistics.FRAMES_PER_EPISODE for episode in ours)
    assert 0.0 < touch_statistics.Reading.of(ours).rows()["touch rate"][0] <= 1.0
    on_plate, viewed = our_digits["larger side, on the plate (cm)"][0], our_digits["larger side, 3-D view (cm)"][0]
    assert 1.4 < on_plate <= 10.0 and on_plate < viewed < on_plate + 1.0


def test_the_results_page_is_written_from_the_curves(tmp_path, monkeypatch):
    from benchmarks import results_page

    from sb3_apple.experiments.paper import PaperCurves

    results = tmp_path / "results"
    for seed, rows in ((0, ["5000,0.5,0.6,0.4", "10000,0.8,0.9,0.7"]), (1, ["5000,0.7,0.8,0.6"])):  # seed 1 is behind
        run = results / "circle" / "CircleSquare-v0" / "runs" / "crossq" / f"seed_{seed}"
        run.mkdir(parents=True)
        header = "step,accuracy_final,train_accuracy_final,correct_label_prob_final\n"
        (run / "curve.csv").write_text(header + "\n".join(rows) + "\n")
    (results / "circle" / "results.json").write_text(json.dumps({
        "title": "CircleSquare", "env": "CircleSquare-v0", "methods": ["crossq", "sac"], "protocol": "p",
        "machine": "m", "wall_time": {"crossq": "1 h"}, "commands": ["sb3-apple reproduce ..."], "notes": ["n.md"]}))
    (results / "superseded" / "old").mkdir(parents=True)
    (results / "speed.csv").write_text("date,cpu,what,ours,theirs,ratio,command,note\nd,c,w,2,1,2.0x,cmd,n.md\n")
    (results / "open_questions.md").write_text("## Open questions\n")
    (results / "circle" / "CircleSquare-v0" / "curves_clp.png").write_bytes(b"")  # linked; curves.png is not there
    paper = tmp_path / "paper" / "CircleSquare-v0" / "crossq"
    paper.mkdir(parents=True)
    (paper / "train_final.csv").write_text("x,y_mean,y_std\n0,0.5,0.1\n10000,0.7,0.3\n")
    monkeypatch.setattr(results_page, "RESULTS", results)
    monkeypatch.setattr(results_page, "PAGE", tmp_path / "RESULTS.md")
    text = results_page.page(PaperCurves(tmp_path / "paper"))
    # both seeds at 5K, the last step they share; the paper interpolated there
    assert "| crossq | 2 | 5K | 0.600 +- 0.100 | 0.500 +- 0.100 | 0.700 +- 0.100 | - | 0.600 +- 0.200 | 1 h |" in text
    assert "| sac | 0 | - | (no row yet) |" in text
    assert "| 2.0x |" in text and "`superseded/old`" in text and "## Open questions" in text
    assert "(results/circle/CircleSquare-v0/curves_clp.png)" in text and "curves.png)" not in text
    assert "constant prediction" not in text
    # a constant prediction's metric on the same episodes: at the row's step (two run seeds averaged), "-" elsewhere
    (results / "circle" / "CircleSquare-v0" / "constant_prediction.csv").write_text(
        "seed,step,accuracy_final\n0,5000,0.2\n1,5000,0.3\n0,10000,0.9\n")
    text = results_page.page(PaperCurves(tmp_path / "paper"))
    assert "| paper, train final | constant prediction, same episodes | wall time |" in text
    assert "| crossq | 2 | 5K | 0.600 +- 0.100 | 0.500 +- 0.100 | 0.700 +- 0.100 | - | 0.600 +- 0.200 | 0.250 | 1 h |" in text
    assert "| sac | 0 | - | (no row yet) |  |  |  |  |  | - |" in text


def test_the_authors_seeds_are_read_from_their_tensorboard_files_and_set_beside_ours(tmp_path, monkeypatch):
    """benchmarks/take_off.py: a resumed run of the authors' code has two tensorboard files whose logger steps overlap
    (the later one wins); the windows, the take-off steps and the verdict follow from both sides' curves, and the
    signals that both sides logged (here the temperature) are set side by side."""
    from torch.utils.tensorboard import SummaryWriter

    from benchmarks import results_page
    from benchmarks import take_off as take_off_script
    from sb3_apple.experiments import take_off
    from sb3_apple.experiments.paper import PaperCurves

    def their_run(path, accuracy_by_step):
        """Two starts of one run: the first logs to step 9 and is killed, the second resumes from step 5."""
        for start, stop in ((0, 10), (5, len(accuracy_by_step))):
            writer = SummaryWriter(str(path))
            for step in range(start, stop):
                writer.add_scalar("axes/train_env_steps", 500.0 * (step + 1), step)
                value = accuracy_by_step[step] if start or step < 5 else -1.0  # lost steps, redone by the resume
                writer.add_scalar("train_env/final_accuracy", value, step)
                writer.add_scalar("sac/actor/alpha", 0.5 if step % 2 else 0.7, step)
            writer.close()

    folder = tmp_path / "results"
    theirs = folder / "CircleSquare-v0" / "theirs" / "sac"
    for seed, take_off_at in ((2, 9), (3, 14)):  # from logger step 9 (env step 5K) and 14 (7.5K) on at 0.9
        run = tmp_path / f"jax_{seed}"
        their_run(run, [0.5] * take_off_at + [0.9] * (20 - take_off_at))
        take_off_script.write_extract(run, theirs / f"seed_{seed}.csv")
    side, steps, values = take_off_script.extract(tmp_path / "jax_2")
    assert side == "theirs" and set(values) == {"train_accuracy_final", "alpha"}
    np.testing.assert_array_equal(steps, 500.0 * np.arange(1, 21))
    assert (values["train_accuracy_final"] >= 0).all()  # the killed start's values of steps 5-9 were replaced
    for seed, take_off_row in ((0, 3), (1, 2)):  # ours: rows every 2.5K, take-off at 7.5K and 5K
        run = folder / "CircleSquare-v0" / "runs" / "sac" / f"seed_{seed}"
        run.mkdir(parents=True)
        rows = [f"{2500 * (i + 1)},0.5,{0.85 if i >= take_off_row - 1 else 0.4}" for i in range(3)]
        (run / "curve.csv").write_text("step,accuracy_final,train_accuracy_final\n" + "\n".join(rows) + "\n")
        writer = SummaryWriter(str(run / "tb" / "sac_1"))  # ours logs against env steps
        for step in range(1250, 7501, 1250):
            writer.add_scalar("train/ent_coef", 0.1 * (seed + 1), step)
        writer.close()
        take_off_script.write_extract(run, run / "signals.csv")
    assert take_off_script.extract(run)[0] == "ours"
    running = folder / "CircleSquare-v0" / "runs" / "sac" / "seed_2"  # at 2.5K of 7.5K: shown, not counted
    running.mkdir(parents=True)
    (running / "curve.csv").write_text("step,accuracy_final,train_accuracy_final\n2500,0.5,0.4\n")
    (folder / "results.json").write_text(json.dumps({
        "title": "SAC beside theirs", "env": "CircleSquare-v0", "theirs": "sac", "steps": 7500, "protocol": "p",
        "machine": "m", "commands": ["sb3-apple reproduce ..."], "notes": ["n.md"]}))
    lines = take_off.report(folder, PaperCurves(None), plot=True)
    # theirs: the mean of the values logged at 2.5K < step <= 5K (seed 2: 0.5 four times, then 0.9)
    assert "| 5K | 0.625 +- 0.225 (2) | 0.540 +- 0.040 (2) | - |" in lines
    assert "| ours | 0: 7.5K | 1: 5K | 2: - |" in lines and "| theirs | 2: 7.5K | 3: 10K |" in lines
    verdict = next(line for line in lines if line.startswith("Verdict: "))
    assert verdict == ("Verdict: our seeds reach 0.8 train final at 6.2K +- 1.2K env steps (mean +- std over 2 "
                       "seeds), the authors' at 8.8K +- 1.2K (2 seeds): ours 2.5K earlier, more than the seeds' "
                       "spread (1.2K, the pooled std); an exact permutation test of the mean difference (all 6 "
                       "splits of the seeds) gives p = 0.67, so at 2 + 2 seeds it is not told from chance. Short "
                       "of the runs' 7.5K, not counted: ours 2 (at 2.5K).")
    # the temperature, the one signal both sides logged: ours 0.1 and 0.2 (seeds 0, 1), theirs 0.7 and 0.5 in turn
    assert "| env steps | temperature alpha, ours | temperature alpha, theirs |" in lines
    assert "| 5K | 0.15 +- 0.05 (2) | 0.58 +- 0 (2) |" in lines  # theirs: 0.5, 0.7, 0.5, 0.7, 0.5 at 3K-5K
    for plot in ("take_off.png", "signals.png"):
        assert (folder / "CircleSquare-v0" / plot).stat().st_size > 0
    # the results page shows the same, and the README's table ends with the verdict
    monkeypatch.setattr(results_page, "RESULTS", tmp_path)
    monkeypatch.setattr(results_page, "PAGE", tmp_path / "RESULTS.md")
    section = results_page.section(folder, PaperCurves(None))
    assert verdict in section and "![CircleSquare-v0](results/CircleSquare-v0/signals.png)" in section
    assert results_page.readme_table(PaperCurves(None)).endswith("SAC beside theirs: " + verdict[len("Verdict: "):])
    # a side that has not taken off yet leaves the verdict open
    assert "did not reach" in take_off.verdict([5000.0, float("nan")], [7500.0], 0.8)
    # the test counts every split: 4 + 4 seeds that do not overlap are the most extreme 2 of 70 splits
    assert take_off.permutation_p(np.array([1.0, 2, 3, 4]), np.array([5.0, 6, 7, 8])) == (2 / 70, 70)
    assert take_off.verdict([1.0, 2, 3, 4], [5.0, 6, 7, 8], 0.8).endswith("p = 0.03: a difference to be found in the code.")


def test_init_statistics_score_a_known_network_output_and_read_random_episodes(tmp_path, capsys):
    """benchmarks/init_statistics.py: uniform logits score one bit, the entropy is -log pi; the episodes file holds
    17 observations per episode and our policy's statistics are read from it."""
    states = np.full((2, 3, 4), 2.0)
    row = init_statistics.statistics(states, np.zeros((2, 3, 2)), np.array([0, 1]), np.full((2, 3), -1.5),
                                     np.array([1.0, 3.0]))
    assert row["state_rms"] == 2.0 and row["cross_entropy_bits"] == pytest.approx(1.0)
    assert row["entropy"] == 1.5 and row["q_mean"] == 2.0 and row["q_std"] == 1.0
    path = tmp_path / "episodes.npz"
    init_statistics.write_episodes(path, episodes=3)
    capsys.readouterr()
    data = np.load(path)
    assert data["glimpse"].shape == (3, 17, 5, 5, 1) and data["actions"].shape == (3, 16, 2) and len(data["labels"]) == 3
    init_statistics.ours(path, seeds=2)
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and "+-" in json.loads(lines[-1])["state_rms"]  # one line per seed, then mean +- std


def test_the_authors_weights_load_into_our_policy_by_flax_conventions():
    """benchmarks/init_statistics.py: our weights written in the Flax agent's layout (our_weights_in_flax_layout)
    load back into every tensor of a differently initialised policy (load_their_weights); a missing one is an error
    that names it."""
    torch.set_num_threads(1)
    source, target = AppleSAC("CircleSquare-v0", seed=0).policy, AppleSAC("CircleSquare-v0", seed=1).policy
    weights = init_statistics.our_weights_in_flax_layout(source)
    init_statistics.load_their_weights(target, weights)
    for name, value in source.state_dict().items():
        if "_target" not in name:
            assert torch.equal(target.state_dict()[name], value), name
    del weights["param/predictor_head/inner/bias"]
    with pytest.raises(ValueError, match="param/predictor_head/inner/bias"):
        init_statistics.load_their_weights(AppleSAC("CircleSquare-v0", seed=2).policy, weights)


def test_random_control_updates_starts_our_side_from_given_initial_weights(tmp_path):
    """benchmarks/random_control_updates.py ours --initial-weights: a run starts from the file's weights, not its
    seed's draw (what --save-initial-weights writes back is the file), and the targets start equal to them."""
    first, second = tmp_path / "seed_0.npz", tmp_path / "from_seed_0.npz"
    random_control_updates.ours(0, 40, tmp_path / "a", False, False, False, save_initial_weights=first)
    model = random_control_updates.ours(1, 40, tmp_path / "b", False, False, False, initial_weights=first,
                                        save_initial_weights=second)  # 40 steps: no update yet
    saved, started = np.load(first), np.load(second)
    assert sorted(saved) == sorted(started)
    for key in saved:
        np.testing.assert_array_equal(started[key], saved[key], err_msg=key)
    policy = model.policy
    for online, target in ((policy.backbone, policy.backbone_target), (policy.critics, policy.critics_target)):
        for name, value in online.state_dict().items():
            assert torch.equal(target.state_dict()[name], value), name
    own_draw = init_statistics.our_weights_in_flax_layout(AppleSAC("CircleSquare-v0", seed=1).policy)
    assert not np.array_equal(own_draw["param/predictor_head/inner/kernel"], saved["param/predictor_head/inner/kernel"])


def test_random_control_updates_sets_both_sides_signals_beside_each_other(tmp_path, capsys):
    """benchmarks/random_control_updates.py compare: each signal's mean +- std over seeds per window, both sides."""
    for name, rows in (("ours_0", [(250, 40.0, 2.0), (750, 20.0, 1.5)]), ("ours_1", [(300, 60.0, 2.2)]),
                       ("theirs_0", [(260, 80.0, 2.5), (760, 30.0, 2.0)])):
        (tmp_path / f"{name}.csv").write_text("step,critic_loss,prediction_loss\n"
                                              + "".join(f"{s},{c},{p}\n" for s, c, p in rows))
    random_control_updates.compare([tmp_path / "ours_0.csv", tmp_path / "ours_1.csv"], [tmp_path / "theirs_0.csv"], 500)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| env steps | critic loss, ours | critic loss, theirs | prediction loss, ours")
    assert lines[2] == "| 0.5K | 50 +- 10 (2) | 80 (1) | 2.1 +- 0.1 (2) | 2.5 (1) |"
    assert lines[3].startswith("| 1K | 20 (1) | 30 (1) |")


def test_the_first_update_beside_the_authors_reads_their_capture_and_finds_our_own_step_equal(tmp_path, capsys):
    """benchmarks/init_statistics.py same-first-update on a capture made from our own policy and step: the reward of
    the last step, the gradients and the optimizer step agree to float precision."""
    torch.set_num_threads(1)
    model = AppleSAC("CircleSquare-v0", seed=0, schedule_horizon=250_000)
    policy = model.policy
    policy.set_training_mode(False)
    episodes = tmp_path / "episodes.npz"
    init_statistics.write_episodes(episodes, episodes=4)
    data = np.load(episodes)
    labels = np.broadcast_to(data["labels"][:, None], data["time_step"].shape)
    batch = {"glimpse": np.round(data["glimpse"] * 255).astype(np.uint8), "glimpse_pos": data["glimpse_pos"],
             "time_step": data["time_step"], "action": np.concatenate([data["actions"], data["actions"][:, :1]], 1),
             "terminated": np.eye(17, dtype=bool)[[16] * 4], "base_reward": np.zeros((4, 17), np.float32),
             "label": labels.astype(np.int32), "valid": np.ones((4, 17), bool)}
    observations = {"glimpse": torch.as_tensor(batch["glimpse"] / 255.0, dtype=torch.float32),
                    "glimpse_pos": torch.as_tensor(data["glimpse_pos"]), "time_step": torch.as_tensor(data["time_step"])}
    with torch.no_grad():  # the last step's target is its reward: minus the prediction's loss in bits
        logits = policy.prediction_head(policy.backbone(observations)[:, -2])
        last = -torch.nn.functional.cross_entropy(logits, torch.as_tensor(data["labels"]).long(), reduction="none") / np.log(2)
    target = np.full((4, 16), -5.0, np.float32)
    target[:, -1] = last.numpy()
    weights = init_statistics.our_weights_in_flax_layout(policy)
    states = policy.backbone(observations)
    q = policy.q_values(states[:, :-1].reshape(-1, states.shape[-1]), torch.as_tensor(data["actions"]).reshape(-1, 2))
    sum(((qj - torch.as_tensor(target).reshape(-1)) ** 2).mean() for qj in q).backward()
    gradients = {"grad" + key[len("param"):]: value for key, value in _in_flax_layout_of_grads(policy).items()}
    policy.critic_optimizer.step()
    after = init_statistics.our_weights_in_flax_layout(policy)
    for name, arrays in (("weights", weights), ("batch", batch), ("target", {"target": target}),
                         ("gradients", gradients), ("weights_after", after)):
        np.savez(tmp_path / f"{name}.npz", **arrays)
    capsys.readouterr()
    differences = init_statistics.same_first_update(tmp_path, draws=2)
    assert json.loads(capsys.readouterr().out.splitlines()[0])["reward_last_step_max_abs_difference"] < 1e-4
    assert differences["gradients_max_relative_difference"] < 1e-5
    assert differences["optimizer_step_max_relative_difference"] < 1e-5


def _in_flax_layout_of_grads(policy) -> dict[str, np.ndarray]:
    """The gradients of the backbone and the critics in the Flax layout (the heads' entries left out, as their critic
    step's gradients have none)."""
    holder = AppleSAC("CircleSquare-v0", seed=0).policy
    with torch.no_grad():
        for target, source in zip(holder.parameters(), policy.parameters(), strict=True):
            target.copy_(source.grad if source.grad is not None else torch.zeros_like(source))
    return {key: value for key, value in init_statistics.our_weights_in_flax_layout(holder).items()
            if not key.startswith(("param/actor_head", "param/predictor_head"))}

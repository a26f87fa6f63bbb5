"""mixip.plotting: figures with the expected artists, drawn without a display."""

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

from matplotlib.collections import PolyCollection  # noqa: E402

from mixip.plotting import agent_groups, plot_prediction  # noqa: E402


@pytest.fixture(scope="module")
def case(fitted, handover):
    traj, phases = handover[45], handover.phases(45)
    n = len(traj) // 3
    pred = fitted.predict(traj[:n, :6], phases=phases[:n], at=phases)
    return traj, phases, n, pred


def _data_axes(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def test_agent_groups():
    assert agent_groups(["a[0]", "a[1]", "b[0]", "c"]) == [("a", [0, 1]), ("b", [2]),
                                                           ("c", [3])]


def test_every_controlled_dof_has_mean_band_truth_and_the_observed_line(case):
    traj, phases, n, pred = case
    fig = plot_prediction(pred, truth=traj[:, 6:])
    axes = _data_axes(fig)
    assert len(axes) == 6
    for d, ax in enumerate(axes):
        assert ax.get_title() == f"follower[{d}]"
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == 1
        lines = ax.get_lines()          # mean, truth, observed-until
        assert len(lines) == 3
        np.testing.assert_allclose(lines[0].get_ydata(), pred.mean[:, d])
        np.testing.assert_allclose(lines[1].get_ydata(), traj[:, 6 + d])
        assert lines[2].get_xdata()[0] == pytest.approx(pred.phase)
        low, high = pred.band()
        path = bands[0].get_paths()[0].vertices
        assert path[:, 1].min() == pytest.approx(low[:, d].min())
        assert path[:, 1].max() == pytest.approx(high[:, d].max())
    assert [ax.get_xlabel() for ax in axes] == ["phase"] * 6    # one row: every panel


def test_the_observed_agent_row_and_a_time_axis(case):
    traj, phases, n, pred = case
    fig = plot_prediction(pred, truth=traj[:, 6:], observed=traj[:, :6], observed_phases=phases,
                          observed_names=[f"leader[{i}]" for i in range(6)], duration=4.0)
    axes = _data_axes(fig)
    assert len(axes) == 12
    first = axes[0]
    assert first.get_title() == "leader[0]" and first.get_ylabel() == "leader (observed)"
    seen, unseen, until = first.get_lines()
    assert len(seen.get_xdata()) == n and len(unseen.get_xdata()) == len(traj) - n
    np.testing.assert_allclose(seen.get_xdata(), 4.0 * phases[:n])
    assert until.get_xdata()[0] == pytest.approx(4.0 * pred.phase)
    assert [ax.get_xlabel() for ax in axes] == [""] * 6 + ["time [s]"] * 6


def test_draws_into_a_given_figure_and_checks_its_input(case):
    import matplotlib.pyplot as plt

    traj, phases, n, pred = case
    fig = plt.figure()
    assert plot_prediction(pred, fig=fig) is fig
    with pytest.raises(ValueError, match=r"truth must have the prediction's shape \("):
        plot_prediction(pred, truth=traj[:, :3])
    with pytest.raises(ValueError, match="observed needs observed_phases"):
        plot_prediction(pred, observed=traj[:, :6])
    with pytest.raises(ValueError, match="expected 5 observed_phases"):
        plot_prediction(pred, observed=traj[:5, :6], observed_phases=phases[:4])
    with pytest.raises(ValueError, match="duration must be a number of seconds > 0"):
        plot_prediction(pred, duration=0)
    plt.close("all")


# ------------------------------------------------------------------ over a session's steps
@pytest.fixture(scope="module")
def run(handover):
    import mixip

    model = mixip.InteractionPrimitives(observed="leader", n_basis=8, phase="bip").fit(
        handover.subset(range(40)))
    traj = handover[45]
    session = model.session()
    results = [session.step(row, t=0.02 * i) for i, row in enumerate(traj[:, :6])]
    return model, results, np.linspace(0, 1, len(traj))


def test_phase_plot_has_estimate_band_and_truth(run):
    from mixip.plotting import plot_phase

    _, results, truth = run
    fig = plot_phase(results, truth=truth)
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.get_lines()}
    np.testing.assert_allclose(lines["estimated"].get_ydata(), [r.phase for r in results])
    np.testing.assert_allclose(lines["true"].get_ydata(), truth)
    np.testing.assert_allclose(lines["estimated"].get_xdata(), 0.02 * np.arange(len(results)))
    assert sum(isinstance(c, PolyCollection) for c in ax.collections) == 1
    assert ax.get_xlabel() == "time [s]"
    with pytest.raises(ValueError, match=r"truth must hold one phase per step"):
        plot_phase(results, truth=truth[:-1])
    with pytest.raises(ValueError, match="needs the StepResults of at least one"):
        plot_phase([])


def test_responsibilities_are_stacked_to_one(handover):
    import mixip
    from mixip.datasets import synthetic_handover
    from mixip.plotting import plot_responsibilities

    data = synthetic_handover(40, n_tasks=2, rng=2)
    demos = data.demonstrations()
    model = mixip.InteractionPrimitives(observed="leader", n_basis=6).fit(
        demos.subset(range(36)), labels=data.labels[:36])
    session = model.session()
    traj, ph = demos[37], demos.phases(37)
    results = [session.step(row, phase=p) for row, p in zip(traj[:, :6], ph, strict=True)]
    fig = plot_responsibilities(results, names=["left", "right"])
    (ax,) = fig.axes
    areas = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(areas) == 2
    top = areas[-1].get_paths()[0].vertices[:, 1].max()
    assert top == pytest.approx(1.0)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["left", "right"]
    assert ax.get_xlabel() == "reading"
    with pytest.raises(ValueError, match=r"expected 2 names \(one per component\), got 1"):
        plot_responsibilities(results, names=["one"])


def test_weights_pca_scatters_every_demonstration_in_3d(run):
    from mixip.plotting import plot_weights_pca

    model, _, _ = run
    fig = plot_weights_pca(model)
    (ax,) = fig.axes
    assert ax.name == "3d"
    points = sum(len(c.get_offsets()) for c in ax.collections)
    assert points == len(model.weights_) + len(model.mixture_.means)
    assert ax.get_xlabel().startswith("PC1 (")
    fig = plot_weights_pca(model, labels=np.arange(40) % 2)
    assert len(fig.axes[0].collections) == 3
    with pytest.raises(ValueError, match=r"labels must hold one label per training "
                                         r"demonstration, shape \(40,\)"):
        plot_weights_pca(model, labels=[0, 1])


def test_plot_frames_shows_each_image_with_its_time():
    import matplotlib.pyplot as plt

    from mixip.plotting import plot_frames

    frames = [(0.0, np.zeros((4, 6, 3), np.uint8)), (1.25, np.full((4, 6, 3), 200, np.uint8))]
    fig = plot_frames(frames, title="episode")
    axes = fig.get_axes()
    assert len(axes) == 2 and [ax.get_title() for ax in axes] == ["t = 0.0 s", "t = 1.2 s"]
    np.testing.assert_array_equal(axes[1].get_images()[0].get_array(), frames[1][1])
    assert fig._suptitle.get_text() == "episode"
    again = plt.figure()
    assert plot_frames(frames[:1], fig=again) is again and len(again.get_axes()) == 1
    with pytest.raises(ValueError, match=r"frame 0: an image must have shape \(height, width, "
                                         r"3 or 4\), got \(4, 6\)"):
        plot_frames([(0.0, np.zeros((4, 6)))])
    with pytest.raises(ValueError, match="at least one"):
        plot_frames([])

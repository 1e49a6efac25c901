import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from apnjax import fields, plot  # noqa: E402

DOMAIN = (0.0, 5.0, 0.0, 5.0)


def test_trajectories_draw_the_given_paths_and_the_optimum(tmp_path):
    path = np.stack([np.linspace(0, 5, 20), np.linspace(0, 5, 20) ** 2 / 5], -1)
    optimum = np.stack([np.linspace(0, 5, 30), np.linspace(0, 5, 30)], -1)
    figure = plot.trajectories(fields.linear(0.6), DOMAIN, [path], (0, 0), (5, 5),
                               target_radius=0.1, optimal_path=optimum, labels=["learned"])
    assert isinstance(figure, Figure)
    lines = figure.axes[0].get_lines()
    np.testing.assert_allclose(lines[0].get_xydata(), path)
    dashed = [line for line in lines if line.get_linestyle() == "--"]
    assert len(dashed) == 1
    np.testing.assert_allclose(dashed[0].get_xydata(), optimum)
    figure.savefig(tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 1000


def test_background_speed_and_potential():
    x, y, speed = plot.field_background(fields.shear(-0.8), (-0.5, 0.5, -1, 1), n=11)
    np.testing.assert_allclose(speed[5], 0.8, rtol=1e-6)  # centre line y = 0: |f| = |k|
    potential_field = fields.grf(4.0, 1.0, seed=0, n=64)
    _, _, potential = plot.field_background(potential_field, (0, 10, 0, 10), quantity="potential")
    assert potential.min() >= -1.0 - 1e-6 and potential.max() <= 1.0 + 1e-6
    with pytest.raises(ValueError, match="needs a field made from a potential"):
        plot.field_background(fields.linear(1.0), DOMAIN, quantity="potential")


@pytest.mark.parametrize("kind", ["heading", "value"])
def test_cell_map_orients_cells_as_the_env(kind):
    values = np.zeros((4, 3))
    values[3, 0] = 1.0  # the cell at the largest x and smallest y
    figure = plot.cell_map(values, (0, 4, 0, 3), kind=kind, start=(0.5, 0.5), target=(3.5, 2.5))
    image = figure.axes[0].get_images()[0].get_array()
    assert image.shape == (3, 4)  # imshow rows are y
    assert image[0, 3] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="values must have shape"):
        plot.cell_map(np.zeros(5), DOMAIN)


def test_learning_curves_band_and_mean():
    curves = np.array([[1.0, 2.0, 3.0], [3.0, 4.0, np.inf]])
    figure = plot.learning_curves(np.arange(3), curves, ylabel="T", reference=2.5)
    mean = figure.axes[0].get_lines()[0].get_ydata()
    np.testing.assert_allclose(mean, [2.0, 3.0, 3.0])
    with pytest.raises(ValueError, match="curves must have shape"):
        plot.learning_curves(np.arange(4), curves, ylabel="T")


def test_resample_path_is_uniform_in_arc_length():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]])
    resampled = plot.resample_path(path, 5)
    np.testing.assert_allclose(resampled, [[0, 0], [1, 0], [1, 1], [1, 2], [1, 3]])


def test_seed_paths_average():
    paths = [np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[0.0, 0.0], [1.0, -1.0]])]
    figure = plot.seed_paths(paths, (0, 0), (1, 0), highlight=[0])
    average = [line for line in figure.axes[0].get_lines() if "average" in str(line.get_label())]
    np.testing.assert_allclose(average[0].get_xydata()[-1], [1.0, 0.0], atol=1e-12)

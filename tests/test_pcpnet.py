import numpy as np
import pytest

from ocmg_o3d.eval import pcpnet


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    p = rng.normal(size=(100, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    idx = np.array([3, 1, 99])
    pcpnet.write_cloud(tmp_path, "ball100k", p, n, idx)
    pcpnet.write_cloud(tmp_path, "ball100k_noise_white_1.00e-02", p + 0.001, n)
    pcpnet.write_list(tmp_path / "set.txt", ["ball100k", "ball100k_noise_white_1.00e-02"])
    c = pcpnet.read_cloud(tmp_path, "ball100k")
    assert np.abs(c.points - p).max() <= 5e-7 and np.abs(c.normals - n).max() <= 5e-7
    assert np.array_equal(c.pidx, idx)
    samples = list(pcpnet.samples_from_folder(tmp_path, pcpnet.read_list(tmp_path / "set.txt")))
    assert [s.variant for s in samples] == ["clean", "low"]
    assert np.allclose(samples[1].clean_points, c.points)  # clean counterpart found
    assert len(samples[1].eval_idx) == 100  # no .pidx: protocol subset (all 100)


def test_variant_names():
    assert pcpnet.variant_of("fandisk100k") == "clean"
    assert pcpnet.variant_of("fandisk100k_noise_white_5.00e-02") == "med"
    assert pcpnet.variant_of("fandisk100k_noise_white_1.00e-01") == "high"
    assert pcpnet.variant_of("fandisk100k_ddist_minmax") == "gradient"
    assert pcpnet.variant_of("fandisk100k_ddist_minmax_layers") == "stripe"
    assert pcpnet.base_name("fandisk100k_noise_white_1.00e-02") == "fandisk100k"


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        pcpnet.read_cloud(tmp_path, "missing")
    np.savetxt(tmp_path / "a.xyz", np.zeros((3, 3)))
    np.savetxt(tmp_path / "a.normals", np.zeros((2, 3)))
    with pytest.raises(ValueError, match="3 points but 2 normals"):
        pcpnet.read_cloud(tmp_path, "a")


@pytest.mark.shared
def test_reads_shared_pcpnet_files(shared_data):
    part = shared_data / "pcpnet_partial"
    off = pcpnet.read_cloud(part / "official_partial", "fandisk100k")
    assert off.points.shape == (100_000, 3) and off.normals is None and off.pidx is None
    pidx = np.loadtxt(part / "official_partial" / "armadillo100k.pidx", dtype=np.int64)
    assert len(np.unique(pidx)) == 5000 and pidx.min() == 6 and pidx.max() == 99991
    early = pcpnet.read_cloud(part / "early_2017_hexygen", "fandisk100k")
    assert early.points.shape == (100_000, 3) and early.normals.shape == (100_000, 3)
    assert np.allclose(np.linalg.norm(early.normals, axis=1), 1, atol=1e-4)
    names = pcpnet.read_list(part / "lists" / "trainingset_whitenoise.txt")
    assert len(names) == 32 and names[0] == "fandisk100k"
    assert [pcpnet.variant_of(n) for n in names[::8]] == ["clean", "low", "med", "high"]

"""The vocabulary training command: its scene list, bad input, and training from kept descriptors."""

import numpy as np

from apps.loop_closure import train_vocab
from apps.loop_closure.vocabulary import Vocabulary
from superlidar.cli import main
from superlidar.sim.scenes import DEFAULT_SCENES



def test_training_scenes_add_seeds_of_each_kind_never_the_benchmarks():
    base = train_vocab.training_scenes(0)
    assert base == list(train_vocab.TRAIN_SCENES)
    more = train_vocab.training_scenes(2)
    extra = more[len(base):]
    kinds = [DEFAULT_SCENES[n][0] for n in base]
    assert extra == [(k, 300) for k in kinds] + [(k, 301) for k in kinds]
    assert all(seed < 1000 for _, seed in extra)          # the loop benchmark's scenes are 1000+



def test_bad_conditions_are_one_line_and_status_2(capsys, tmp_path):
    out = tmp_path / "voc.npz"
    assert main(["train", "vocabulary", "--set", "conditions=dusk", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dusk" in err[0]
    assert not out.exists()



def test_trains_from_kept_descriptors(tmp_path):
    rng = np.random.default_rng(0)
    centres = rng.integers(0, 256, (4, 32), dtype=np.uint8)
    sets = []
    for i in range(6):            # six "images" of noisy copies of four binary patterns
        d = np.repeat(centres, 30, axis=0)
        flip = np.packbits(rng.random((len(d), 256)) < 0.05, axis=1)
        sets.append(d ^ flip)
    kept = tmp_path / "desc.npz"
    np.savez(kept, descriptors=np.concatenate(sets), counts=np.array([len(s) for s in sets]),
             densifier=np.array("test"))
    out = tmp_path / "voc.npz"
    assert main(["train", "vocabulary", "--descriptors", str(kept), "--set", "k=4", "--set", "depth=1",
                 "--out", str(out)]) == 0
    voc = Vocabulary.load(out)
    assert voc.size == 4
    assert voc.info["n_images"] == 6 and voc.info["densifier"] == "test"
    # each pattern is its own word, and a word in every image has idf log(6/6) = 0
    words = voc.quantize(centres)
    assert len(set(words.tolist())) == 4
    assert np.allclose(voc.idf, 0.0)

"""ProjectiveModel: the MODEL.yaml contract (round trip, malformed files) and its predictions."""
import numpy as np
import pytest
import yaml

from projective_servo.errors import InputError, ModelFileError
from projective_servo.model import FORMAT, ProjectiveModel
from sim_bridge.testing.synthetic import metric_chain_points, pixels, projective_scene


@pytest.fixture
def scene():
    rng = np.random.default_rng(7)
    P_l, P_r, G, M0, truth = projective_scene(rng)
    q0 = np.radians([10, -20, 30, 0, 15, 5])
    # the model's zero reference is q0: prediction uses q - q0 as the chain's displacement
    model = ProjectiveModel(joints=[{'name': f'joint_{k + 1}', 'type': 'revolute'} for k in range(6)],
                            zero_reference=q0, P_left=P_l, P_right=P_r, generators=G, points=M0,
                            quality={'rms_px': np.float64(0.4), 'per_view': np.arange(3)})
    return model, truth, q0


def test_predict_matches_metric_truth(scene):
    model, truth, q0 = scene
    q = q0 + np.array([0.2, -0.1, 0.3, 0.4, -0.2, 0.5])
    left, right = model.predict(q)
    N = metric_chain_points(truth['twists'], q - q0, truth['N0'])
    np.testing.assert_allclose(left, pixels(truth['P_left_metric'], N), atol=1e-8)
    np.testing.assert_allclose(right, pixels(truth['P_right_metric'], N), atol=1e-8)


def test_roundtrip(tmp_path, scene):
    model, _, q0 = scene
    model.points[3] = np.nan
    model = ProjectiveModel(**{k: getattr(model, k) for k in ('joints', 'zero_reference', 'P_left', 'P_right',
                                                              'generators', 'points', 'quality')})
    path = model.save(tmp_path / 'MODEL.yaml')
    data = yaml.safe_load(path.read_text())
    assert data['format'] == FORMAT and data['points'][3] is None
    assert data['quality'] == {'rms_px': 0.4, 'per_view': [0, 1, 2]}
    loaded = ProjectiveModel.load(path)
    np.testing.assert_array_equal(loaded.generators, model.generators)
    np.testing.assert_array_equal(loaded.zero_reference, model.zero_reference)
    assert loaded.joint_names == model.joint_names and loaded.kinds == ['revolute'] * 6
    left, right = loaded.predict(q0 + 0.1)
    assert np.isnan(left[3]).all() and np.isfinite(np.delete(left, 3, axis=0)).all()
    np.testing.assert_array_equal(left, model.predict(q0 + 0.1)[0])


def test_image_jacobian_selection(scene):
    model, _, q0 = scene
    J = model.image_jacobian(q0, markers=[0, 1, 2])
    J_all = model.image_jacobian(q0)
    assert J.shape == (12, 6) and J_all.shape == (28, 6)
    np.testing.assert_allclose(J, J_all[:12])
    with pytest.raises(InputError, match='marker id 9'):
        model.image_jacobian(q0, markers=[9])
    with pytest.raises(InputError, match='6 values'):
        model.predict(q0[:5])


def _mutate(model, **changes):
    data = model.to_dict()
    data.update(changes)
    return yaml.safe_dump(data)


@pytest.mark.parametrize('changes, field', [
    ({'format': 'projective_servo/model/v0'}, 'format'),
    ({'joints': [{'name': 'a', 'type': 'helical'}]}, 'type'),
    ({'zero_reference': [0.0, 1.0]}, 'zero_reference'),
    ({'P_left': [[1, 0, 0, 0]]}, 'P_left'),
    ({'P_right': 'abc'}, 'P_right'),
    ({'generators': [[[0.0] * 4] * 4]}, 'generators'),
    ({'points': [[1, 2, 3]]}, r'points\[0\]'),
    ({'points': None}, 'points'),
    ({'marker_ids': [1, 1, 2, 3, 4, 5, 6]}, 'marker_ids'),
    ({'generators': [np.eye(4).tolist()] * 6}, r"generators\[0\] \(joint 'joint_1', revolute\).*G\^3 = -G"),
])
def test_malformed_fields_are_named(scene, changes, field):
    model, _, _ = scene
    with pytest.raises(ModelFileError, match=field):
        ProjectiveModel.from_yaml(_mutate(model, **changes))


def test_generator_of_the_wrong_type_is_refused(scene):
    model, _, _ = scene
    data = model.to_dict()
    data['joints'][2]['type'] = 'prismatic'          # a p-rotation generator is no p-translation
    with pytest.raises(ModelFileError, match=r"generators\[2\].*G\^2 = 0"):
        ProjectiveModel.from_dict(data)


def test_truncated_and_missing_files(tmp_path, scene):
    model, _, _ = scene
    text = model.to_yaml()
    bad = tmp_path / 'trunc.yaml'
    bad.write_text(text[: len(text) // 2])
    with pytest.raises(ModelFileError, match='trunc.yaml'):
        ProjectiveModel.load(bad)
    with pytest.raises(ModelFileError, match='cannot be read'):
        ProjectiveModel.load(tmp_path / 'absent.yaml')
    nan_text = text.replace('generators:', 'generators_old:', 1)
    with pytest.raises(ModelFileError, match='generators: missing'):
        ProjectiveModel.from_yaml(nan_text)


def test_failed_save_keeps_previous_file(tmp_path, scene, monkeypatch):
    model, _, _ = scene
    path = model.save(tmp_path / 'MODEL.yaml')
    before = path.read_text()

    def boom(*_a, **_k):
        raise OSError('disk full')
    monkeypatch.setattr('projective_servo.files.os.replace', boom)
    model.quality['changed'] = True
    with pytest.raises(OSError, match='disk full'):
        model.save(path)
    assert path.read_text() == before
    assert list(tmp_path.iterdir()) == [path]


def test_the_fast_paths_give_the_numbers_of_predict_and_image_jacobian_bit_for_bit(scene):
    """predict_stack (one q, or T at once), predict_and_jacobian and check=False: exactly predict's and
    image_jacobian's numbers; the images kept from the last Jacobian are returned as copies."""
    model, _, q0 = scene
    rng = np.random.default_rng(3)
    Q = q0 + rng.uniform(-1.0, 1.0, (6, 6))
    markers = [5, 0, 3]
    stacks = np.array([np.hstack(model.predict(q, markers)).reshape(-1) for q in Q])
    np.testing.assert_array_equal(model.predict_stack(Q, markers), stacks)
    np.testing.assert_array_equal(model.predict_stack(Q, markers, check=False), stacks)
    for q, stack in zip(Q, stacks):
        J = model.image_jacobian(q, markers)
        np.testing.assert_array_equal(model.predict_stack(q, markers), stack)       # kept from J's evaluation
        s, J2 = model.predict_and_jacobian(q, markers, check=False)
        np.testing.assert_array_equal(s, stack)
        np.testing.assert_array_equal(J2, J)
        s[:] = 0.0
        J2[:] = 0.0
        np.testing.assert_array_equal(model.predict_stack(q, markers), stack)       # a copy was handed out
        np.testing.assert_array_equal(model.image_jacobian(q, markers), J)
    with pytest.raises(InputError, match='6 values'):
        model.predict_stack(Q[:, :5])
    with pytest.raises(InputError, match='NaN or inf'):
        model.predict_stack(np.full(6, np.nan))

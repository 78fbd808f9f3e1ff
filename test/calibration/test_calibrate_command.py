"""``projective-servo calibrate``: OBS.json -> MODEL.yaml, and clear errors."""
import numpy as np

from projective_servo.calibration import multi_angle_protocol
from projective_servo.cli import main
from projective_servo.model import ProjectiveModel
from sim_bridge.testing.scenes import held_out_rms, puma_scene


def test_calibrate_command_writes_a_model(tmp_path, capsys):
    scene = puma_scene('paper')
    obs = scene.observations(multi_angle_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.2,
                             np.random.default_rng(0))
    obs.marker_ids = np.array([31, 7, 12, 5, 90, 44, 2])
    obs.save(tmp_path / 'OBS.json')
    rc = main(['calibrate', '--observations', str(tmp_path / 'OBS.json'), '--out', str(tmp_path / 'MODEL.yaml')])
    assert rc == 0
    model = ProjectiveModel.load(tmp_path / 'MODEL.yaml')
    assert held_out_rms(model, scene, scene.random_poses(20, np.random.default_rng(1))) < 0.3
    assert 'reprojection RMS' in capsys.readouterr().out
    assert set(model.quality) >= {'rms_px', 'per_view_rms_px', 'joint_angles', 'stages'}
    assert model.marker_ids.tolist() == [31, 7, 12, 5, 90, 44, 2]       # the file's ids, in marker order


def test_calibrate_command_reports_degenerate_input(tmp_path, capsys):
    scene = puma_scene('paper')
    obs = scene.observations(multi_angle_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.2,
                             np.random.default_rng(0))
    obs.q[:, 2] = obs.zero_reference[2]
    obs.save(tmp_path / 'OBS.json')
    rc = main(['calibrate', '--observations', str(tmp_path / 'OBS.json'), '--out', str(tmp_path / 'MODEL.yaml')])
    assert rc == 2
    assert "joint 'joint_3' did not move" in capsys.readouterr().err
    assert not (tmp_path / 'MODEL.yaml').exists()


def test_calibrate_command_from_a_recorded_acquisition(tmp_path, monkeypatch):
    import dataclasses

    import sim_bridge.scene
    from projective_servo.calibration import pipeline
    from sim_bridge.testing.run_bag import write_run_bag
    # the simulated tracker publishes ids other than 0..N-1 (and the recorded run's model has them)
    default_ids = sim_bridge.scene.Scene.marker_ids.fget
    monkeypatch.setattr(sim_bridge.scene.Scene, 'marker_ids',
                        property(lambda self: (default_ids(self) * 3 + 20).astype(np.uint32)))
    ids = (default_ids(sim_bridge.scene.load_scene()) * 3 + 20).tolist()
    real_calibrate = pipeline.calibrate
    monkeypatch.setattr(pipeline, 'calibrate',
                        lambda obs, **kw: real_calibrate(dataclasses.replace(obs, marker_ids=ids), **kw))
    run = write_run_bag(tmp_path / 'bag', np.random.default_rng(3), servo_frames=10)
    monkeypatch.setattr(pipeline, 'calibrate', real_calibrate)
    out = tmp_path / 'MODEL.yaml'
    rc = main(['calibrate', '--bag', str(tmp_path / 'bag'), '--out', str(out), '--save-observations',
               str(tmp_path / 'OBS.json'), '--quiet'])
    assert rc == 0
    model = ProjectiveModel.load(out)
    obs = run.observations
    assert model.joint_names == obs.joint_names
    assert model.marker_ids.tolist() == ids != list(range(len(ids)))
    from projective_servo.observations import Observations
    assert Observations.load(tmp_path / 'OBS.json').marker_ids.tolist() == ids
    # the model explains the recorded views to the noise level of the averaged features
    errs = []
    for v in range(obs.n_views):
        pl, pr = model.predict(obs.q[v])
        errs.append(np.concatenate([(pl - obs.left[v]).ravel(), (pr - obs.right[v]).ravel()]))
    e = np.concatenate(errs)
    assert np.sqrt(np.nanmean(e ** 2)) < 0.5

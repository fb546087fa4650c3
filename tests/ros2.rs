//! `streetcross::ros2`: a prediction and a light reading as the fields of
//! Autoware's PredictedObjects and TrafficLightGroup.

use streetcross::crossing::{Light, LightState};
use streetcross::nets::ia_tcnn::Prediction;
use streetcross::ros2::{self, Duration, label, light};
use streetcross::scene::window::WindowBuilder;
use streetcross::scene::{AgentClass, Detection, Profile, TimedDetection};

fn walker(t: f64, id: u64, x: f32, y: f32) -> TimedDetection {
    TimedDetection {
        t,
        detection: Detection {
            track_id: id,
            class: AgentClass::Pedestrian,
            x,
            y,
            v: None,
            yaw: None,
        },
    }
}

#[test]
fn a_prediction_becomes_one_object_per_occupied_slot() {
    // Track 9 walks along +y, 0.5 m a frame; slot 1 stays empty.
    let dets: Vec<TimedDetection> = (0..4)
        .map(|f| walker(f as f64 * 0.4, 9, 2.0, 0.5 * f as f32))
        .collect();
    let window = WindowBuilder::new(2, 4, Profile::Xy)
        .unwrap()
        .build_latest(&dets)
        .unwrap();
    let (n, t) = (2, 3);
    let prediction = Prediction {
        batch: 1,
        n_max: n,
        t_pred: t,
        mean_dims: 2,
        // Slot 0 goes on along +y, then turns to +x.
        mean: vec![2.0, 2.0, 2.0, 2.5, 2.5, 2.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        sigma: vec![0.5, 2.0, 0.5, 2.0, 0.5, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        rho: vec![0.5, 0.5, 0.5, 0.0, 0.0, 0.0],
        p_valid: vec![0.9, 0.8, 0.7, 0.0, 0.0, 0.0],
        quat: Vec::new(),
    };
    let step = ros2::time_step(&window, None).unwrap();
    assert!((step - 0.4).abs() < 1e-12);
    let objects =
        ros2::predicted_objects(&prediction, &window, &[label::PEDESTRIAN], step).unwrap();
    assert_eq!(objects.len(), 1);
    let o = &objects[0];
    assert_eq!(o.track_id, 9);
    assert_eq!(o.object_id[15], 9);
    assert_eq!(o.object_id[..8], [0; 8]);
    assert_eq!(o.label, label::PEDESTRIAN);
    assert_eq!(o.existence_probability, 0.9);
    assert_eq!((o.initial_pose.x, o.initial_pose.y), (2.0, 1.5));
    let yaw = |qz: f64, qw: f64| 2.0 * qz.atan2(qw);
    assert!((yaw(o.initial_pose.qz, o.initial_pose.qw) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    let path = &o.predicted_paths[0];
    assert_eq!(
        path.time_step,
        Duration {
            sec: 0,
            nanosec: 400_000_000
        }
    );
    assert_eq!(path.confidence, 1.0);
    assert_eq!(path.path.len(), 3);
    assert_eq!((path.path[2].x, path.path[2].y), (2.5, 2.5));
    // Along +y, then +x.
    assert!((yaw(path.path[0].qz, path.path[0].qw) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    assert!(yaw(path.path[2].qz, path.path[2].qw).abs() < 1e-9);
    let c = path.covariance[0];
    assert_eq!((c[0], c[1], c[6], c[7]), (0.25, 0.5, 0.5, 4.0));
    assert!(
        c.iter()
            .enumerate()
            .all(|(i, &v)| [0, 1, 6, 7].contains(&i) || v == 0.0)
    );
    assert_eq!(path.p_valid, [0.9, 0.8, 0.7]);
}

#[test]
fn a_prediction_of_another_window_is_refused() {
    let window = WindowBuilder::new(3, 4, Profile::Xy)
        .unwrap()
        .build_latest(&[walker(0.0, 1, 0.0, 0.0)])
        .unwrap();
    let prediction = Prediction {
        batch: 1,
        n_max: 2,
        t_pred: 1,
        mean_dims: 2,
        ..Prediction::default()
    };
    let err = ros2::predicted_objects(&prediction, &window, &[], 0.4).unwrap_err();
    assert!(
        err.to_string().contains("does not belong to the window"),
        "{err}"
    );
    assert!(Duration::from_secs(f64::NAN).is_err());
    assert!(Duration::from_secs(-1.0).is_err());
    assert_eq!(
        Duration::from_secs(2.5).unwrap(),
        Duration {
            sec: 2,
            nanosec: 500_000_000
        }
    );
}

#[test]
fn a_light_reading_becomes_one_element() {
    let reading = |state, class| Light {
        state,
        class,
        probs: vec![0.1, 0.6, 0.2, 0.1],
    };
    let e = ros2::traffic_light_elements(&reading(LightState::Red, 1));
    assert_eq!(e.len(), 1);
    assert_eq!(
        (e[0].color, e[0].shape, e[0].status),
        (light::RED, light::CIRCLE, light::SOLID_ON)
    );
    assert_eq!(e[0].confidence, 0.6);
    let e = ros2::traffic_light_elements(&reading(LightState::Yellow, 3))[0];
    assert_eq!((e.color, e.confidence), (light::AMBER, 0.1));
    let e = ros2::traffic_light_elements(&reading(LightState::Off, 0))[0];
    assert_eq!((e.color, e.status), (light::UNKNOWN, light::SOLID_OFF));
    let e = ros2::traffic_light_elements(&reading(LightState::Other(2), 2))[0];
    assert_eq!(
        (e.color, e.shape, e.status),
        (light::UNKNOWN, light::UNKNOWN, light::UNKNOWN)
    );
    assert_eq!(ros2::agent_label(AgentClass::Car), label::CAR);
    assert_eq!(ros2::agent_label(AgentClass::Cyclist), label::BICYCLE);
    assert_eq!(ros2::agent_label(AgentClass::Other), label::UNKNOWN);
}

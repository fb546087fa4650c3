//! Track-file readers: inline round trips for every format, every error
//! case with its line number, the Social-GAN integer/float frame trap, and
//! the real data files of `../shared/data` when present.

use std::f32::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use streetcross::Error;
use streetcross::io::tracks::{
    self, DUT_FPS, DUT_VEHICLE_ID_OFFSET, MAX_PROBLEMS, SOCIAL_GAN_FPS, TrackTable, TrajnetScene,
};
use streetcross::scene::window::WindowBuilder;
use streetcross::scene::{AgentClass, Detection, Profile, TimedDetection};

/// The problems of an `Error::Invalid`, panicking on anything else.
fn problems(err: Error) -> (String, Vec<String>) {
    match err {
        Error::Invalid { what, problems } => (what, problems),
        other => panic!("expected Error::Invalid, got {other:?}"),
    }
}

/// Asserts that parsing fails with exactly the given problems.
fn assert_problems(result: streetcross::Result<TrackTable>, want: &[&str]) {
    let err = result.expect_err("expected an error");
    let (_, got) = problems(err);
    assert_eq!(got, want);
}

/// A decimal parsed directly as f32, as the readers do.
fn f32_of(s: &str) -> f32 {
    s.parse().unwrap()
}

fn csv(body: &str) -> String {
    format!("t,track_id,class,x,y,v,yaw\n{body}")
}

fn row(t: f64, id: u64, class: AgentClass, x: f32, y: f32) -> TimedDetection {
    posed(t, id, class, x, y, None, None)
}

fn posed(
    t: f64,
    track_id: u64,
    class: AgentClass,
    x: f32,
    y: f32,
    v: Option<f32>,
    yaw: Option<f32>,
) -> TimedDetection {
    let detection = Detection {
        track_id,
        class,
        x,
        y,
        v,
        yaw,
    };
    TimedDetection { t, detection }
}

// ---------------------------------------------------------------- CSV

#[test]
fn csv_round_trip() {
    let text = " t , track_id ,class,x,y,v,yaw\r\n\
                0.0,7,pedestrian,1.5,-2.25,,\r\n\
                \r\n\
                0.4, 7 , Ped ,1.75,-2.0,0.625,1.5\r\n\
                0.4,3,bike,0,0,3.5,\n\
                \t \n\
                0.8,12,vehicle,-1e-3,4e2,,-2.71875\n\
                1.2,12,tram,1,2,0,0";
    let table = tracks::parse_csv(text, "tracks.csv").unwrap();
    assert_eq!(table.source, "tracks.csv");
    let r1 = posed(
        0.4,
        7,
        AgentClass::Pedestrian,
        1.75,
        -2.0,
        Some(0.625),
        Some(1.5),
    );
    let r2 = posed(0.4, 3, AgentClass::Cyclist, 0.0, 0.0, Some(3.5), None);
    let r3 = posed(
        0.8,
        12,
        AgentClass::Car,
        -0.001,
        400.0,
        None,
        Some(-2.71875),
    );
    let r4 = posed(1.2, 12, AgentClass::Other, 1.0, 2.0, Some(0.0), Some(0.0));
    let want = vec![
        row(0.0, 7, AgentClass::Pedestrian, 1.5, -2.25),
        r1,
        r2,
        r3,
        r4,
    ];
    assert_eq!(table.rows, want);
    assert_eq!(table.times(), vec![0.0, 0.4, 0.8, 1.2]);
    assert_eq!(table.track_ids(), vec![3, 7, 12]);
    assert_eq!(
        table.rows[1],
        TimedDetection {
            t: 0.4,
            detection: Detection {
                track_id: 7,
                class: AgentClass::Pedestrian,
                x: 1.75,
                y: -2.0,
                v: Some(0.625),
                yaw: Some(1.5),
            },
        }
    );

    // Written back and read again: the same table.
    let again = tracks::parse_csv(&table.to_csv(), "tracks.csv").unwrap();
    assert_eq!(again, table);
}

#[test]
fn csv_header_only_is_an_empty_table() {
    for text in [
        "t,track_id,class,x,y,v,yaw\n",
        "t,track_id,class,x,y,v,yaw",
        "\n\n t, track_id, class, x, y, v, yaw \r\n\r\n",
    ] {
        let table = tracks::parse_csv(text, "empty.csv").unwrap();
        assert!(table.rows.is_empty(), "{text:?}");
        assert!(table.times().is_empty() && table.track_ids().is_empty());
    }
}

#[test]
fn csv_bad_number_names_file_and_line() {
    // The brief's own example: line 7 (header, 5 rows, bad row).
    let body = "0,1,ped,0,0,,\n".repeat(5) + "0.4,1,ped,abc,0,,\n";
    let err = tracks::parse_csv(&csv(&body), "tracks.csv").unwrap_err();
    assert_eq!(
        err.to_string(),
        "tracks.csv: tracks.csv line 7: x is not a number: \"abc\""
    );
    let (what, list) = problems(err);
    assert_eq!(what, "tracks.csv");
    assert_eq!(list, ["tracks.csv line 7: x is not a number: \"abc\""]);
}

#[test]
fn csv_every_row_error_is_reported() {
    let body = "\
0,1,ped,0,0,,\n\
0,1,ped,0,0,\n\
0,1,ped,0,0,,,\n\
x,1,ped,0,0,,\n\
0,-3,ped,0,0,,\n\
0,1.0,ped,0,0,,\n\
0,99999999999999999999,ped,0,0,,\n\
0,1,,0,0,,\n\
0,1,ped,inf,0,,\n\
NaN,1,ped,0,0,,\n\
0,1,ped,0,1e39,,\n\
0,1,ped,0,0,fast,\n\
0,1,ped,0,0,,-inf\n\
0,two,ped,0,0,,\n\
\n\
0,1,ped,0,0,1,2\n";
    assert_problems(
        tracks::parse_csv(&csv(body), "dir/tracks.csv"),
        &[
            "tracks.csv line 3: expected 7 columns, found 6",
            "tracks.csv line 4: expected 7 columns, found 8",
            "tracks.csv line 5: t is not a number: \"x\"",
            "tracks.csv line 6: track_id is negative: \"-3\"",
            "tracks.csv line 7: track_id is not an integer: \"1.0\"",
            "tracks.csv line 8: track_id is out of range: \"99999999999999999999\"",
            "tracks.csv line 9: class is empty",
            "tracks.csv line 10: x is not finite as f32: \"inf\"",
            "tracks.csv line 11: t is not finite: \"NaN\"",
            "tracks.csv line 12: y is not finite as f32: \"1e39\"",
            "tracks.csv line 13: v is not a number: \"fast\"",
            "tracks.csv line 14: yaw is not finite as f32: \"-inf\"",
            "tracks.csv line 15: track_id is not a number: \"two\"",
        ],
    );
    // `what` is the full source, the problems name the file.
    let (what, _) = problems(tracks::parse_csv(&csv("a,b,c\n"), "dir/tracks.csv").unwrap_err());
    assert_eq!(what, "dir/tracks.csv");
}

#[test]
fn csv_header_errors() {
    assert_problems(
        tracks::parse_csv("", "tracks.csv"),
        &["tracks.csv: file is empty: no header `t,track_id,class,x,y,v,yaw`"],
    );
    assert_problems(
        tracks::parse_csv(" \n\r\n", "tracks.csv"),
        &["tracks.csv: file is empty: no header `t,track_id,class,x,y,v,yaw`"],
    );
    assert_problems(
        tracks::parse_csv("\n0,1,ped,0,0,,\n0,x,ped,0,0,,\n", "tracks.csv"),
        &[
            "tracks.csv line 2: missing header `t,track_id,class,x,y,v,yaw`: found a data row",
            "tracks.csv line 3: track_id is not a number: \"x\"",
        ],
    );
    assert_problems(
        tracks::parse_csv("t,id,class,x,y,v,yaw\n0,1,ped,0,0,,\n", "tracks.csv"),
        &[
            "tracks.csv line 1: wrong header: expected `t,track_id,class,x,y,v,yaw`, \
             found `t,id,class,x,y,v,yaw`",
        ],
    );
    assert_problems(
        tracks::parse_csv("t,track_id,class,x,y\n", "tracks.csv"),
        &[
            "tracks.csv line 1: wrong header: expected `t,track_id,class,x,y,v,yaw`, \
             found `t,track_id,class,x,y`",
        ],
    );
}

#[test]
fn problems_are_capped() {
    let body = "0,1,ped,bad,0,,\n".repeat(MAX_PROBLEMS + 10);
    let (_, list) = problems(tracks::parse_csv(&csv(&body), "tracks.csv").unwrap_err());
    assert_eq!(list.len(), MAX_PROBLEMS + 1);
    assert_eq!(list[0], "tracks.csv line 2: x is not a number: \"bad\"");
    assert_eq!(
        list[MAX_PROBLEMS - 1],
        format!(
            "tracks.csv line {}: x is not a number: \"bad\"",
            MAX_PROBLEMS + 1
        )
    );
    assert_eq!(list[MAX_PROBLEMS], "... and 10 more problems");
}

#[test]
fn agent_class_labels() {
    use AgentClass::*;
    for (label, class) in [
        ("pedestrian", Pedestrian),
        ("ped", Pedestrian),
        ("Person", Pedestrian),
        ("cyclist", Cyclist),
        ("bicycle", Cyclist),
        (" BIKE ", Cyclist),
        ("car", Car),
        ("vehicle", Car),
        ("veh", Car),
        ("dog", Other),
        ("other", Other),
    ] {
        assert_eq!(AgentClass::parse(label), Some(class), "{label:?}");
    }
    assert_eq!(AgentClass::parse(""), None);
    assert_eq!(AgentClass::parse("  "), None);
    assert_eq!(
        AgentClass::names(),
        ["pedestrian", "cyclist", "car", "other"]
    );
    for class in AgentClass::ALL {
        assert_eq!(AgentClass::parse(&class.to_string()), Some(class));
    }
}

#[test]
fn agent_class_codes() {
    for (code, class) in AgentClass::ALL.into_iter().enumerate() {
        assert_eq!(class.code(), code as u32);
        assert_eq!(AgentClass::from_code(code as u32).unwrap(), class);
    }
    for bad in [4, 7, u32::MAX] {
        let (what, problems) = problems(AgentClass::from_code(bad).unwrap_err());
        assert_eq!(what, "class code");
        assert_eq!(
            problems,
            [format!(
                "{bad} is not a class code: 0 pedestrian, 1 cyclist, 2 car, 3 other"
            )]
        );
    }
}

// ---------------------------------------------------------- Social-GAN

#[test]
fn social_gan_integer_and_float_frames_alike() {
    // The trap: `780` (biwi_eth/biwi_hotel test files) and `780.0` (every
    // other file) must give the same rows; ids are floats too.
    let text = "780\t1.0\t8.46\t3.59\n\
                790.0\t1.0\t9.57\t3.79\r\n\
                \n\
                790 2 -0.5 12.000000000000001\n\
                800.0\t2\t-7.69\t-3.17\n";
    let table = tracks::parse_social_gan(text, "biwi.txt", SOCIAL_GAN_FPS).unwrap();
    let want = vec![
        row(780.0 / 25.0, 1, AgentClass::Pedestrian, 8.46, 3.59),
        row(790.0 / 25.0, 1, AgentClass::Pedestrian, 9.57, 3.79),
        row(790.0 / 25.0, 2, AgentClass::Pedestrian, -0.5, 12.0),
        row(800.0 / 25.0, 2, AgentClass::Pedestrian, -7.69, -3.17),
    ];
    assert_eq!(table.rows, want);
    assert_eq!(table.times(), vec![31.2, 31.6, 32.0]);
    assert_eq!(table.track_ids(), vec![1, 2]);

    let ints = tracks::parse_social_gan("780\t1\t1\t2\n", "a", SOCIAL_GAN_FPS).unwrap();
    let floats = tracks::parse_social_gan("780.0\t1.0\t1.0\t2.0\n", "b", SOCIAL_GAN_FPS).unwrap();
    assert_eq!(ints.rows, floats.rows);

    // Another frame rate.
    let t = tracks::parse_social_gan("5 0 0 0", "c", 2.5).unwrap();
    assert_eq!(t.rows[0].t, 2.0);
}

#[test]
fn social_gan_errors() {
    let text = "\
780\t1.0\t8.46\t3.59\n\
780\t1.0\t8.46\n\
780\t1.0\t8.46\t3.59\t0\n\
780.5\t1.0\t8.46\t3.59\n\
780\t-2.0\t8.46\t3.59\n\
-10\t1.0\t8.46\t3.59\n\
780\t1.5\t8.46\t3.59\n\
780\t1.0\tabc\t3.59\n\
780\t1.0\t8.46\tnan\n\
inf\t1.0\t8.46\t3.59\n\
1e300\t1.0\t8.46\t3.59\n\
780,1.0,8.46,3.59\n";
    assert_problems(
        tracks::parse_social_gan(text, "biwi_eth.txt", SOCIAL_GAN_FPS),
        &[
            "biwi_eth.txt line 2: expected 4 columns, found 3",
            "biwi_eth.txt line 3: expected 4 columns, found 5",
            "biwi_eth.txt line 4: frame is not a whole number: \"780.5\"",
            "biwi_eth.txt line 5: pedestrian id is negative: \"-2.0\"",
            "biwi_eth.txt line 6: frame is negative: \"-10\"",
            "biwi_eth.txt line 7: pedestrian id is not a whole number: \"1.5\"",
            "biwi_eth.txt line 8: x is not a number: \"abc\"",
            "biwi_eth.txt line 9: y is not finite as f32: \"nan\"",
            "biwi_eth.txt line 10: frame is not finite: \"inf\"",
            "biwi_eth.txt line 11: frame is out of range (above 2^53): \"1e300\"",
            "biwi_eth.txt line 12: expected 4 columns, found 1",
        ],
    );
    assert_problems(
        tracks::parse_social_gan("\n \n", "biwi_eth.txt", SOCIAL_GAN_FPS),
        &["biwi_eth.txt: file is empty: no rows"],
    );
    for fps in [0.0, -25.0, f64::NAN, f64::INFINITY] {
        let (what, list) =
            problems(tracks::parse_social_gan("0 1 0 0", "biwi_eth.txt", fps).unwrap_err());
        assert_eq!(what, "biwi_eth.txt");
        assert_eq!(
            list,
            [format!(
                "frames_per_second must be finite and > 0, got {fps}"
            )]
        );
    }
}

// ------------------------------------------------------------ TrajNet++

#[test]
fn trajnet_round_trip() {
    let text = r#"{"scene": {"id": 0, "p": 588, "s": 24, "e": 44, "fps": 2.5, "tag": [1, []]}}
{"scene": {"id": 1, "p": 645, "s": 0, "e": 20, "fps": 2.5, "tag": [3, [2, 4]]}}

{"track": {"f": 0, "p": 588, "x": 0.94, "y": -1.85}}
{"track": {"f": 1, "p": 645, "x": -1.29, "y": -10.47, "prediction_number": 0}}
{"track": {"f": 906, "p": 588, "x": 26.93, "y": 7.46}}"#;
    let text = text.replace('\n', "\r\n");
    let (table, scenes) = tracks::parse_trajnet(&text, "lcas.ndjson").unwrap();
    assert_eq!(table.source, "lcas.ndjson");
    assert_eq!(
        table.rows,
        vec![
            row(0.0, 588, AgentClass::Pedestrian, 0.94, -1.85),
            row(0.4, 645, AgentClass::Pedestrian, -1.29, -10.47),
            row(906.0 / 2.5, 588, AgentClass::Pedestrian, 26.93, 7.46),
        ]
    );
    assert_eq!(
        scenes,
        vec![
            TrajnetScene {
                id: 0,
                primary: 588,
                start: 24,
                end: 44,
                fps: Some(2.5),
            },
            TrajnetScene {
                id: 1,
                primary: 645,
                start: 0,
                end: 20,
                fps: Some(2.5),
            },
        ]
    );
    // Only scenes: an empty table, not an error.
    let (t, s) = tracks::parse_trajnet(
        r#"{"scene": {"id": 3, "p": 1, "s": 5, "e": 5}}"#,
        "only_scenes.ndjson",
    )
    .unwrap();
    assert!(t.rows.is_empty());
    assert_eq!(s.len(), 1);
}

#[test]
fn trajnet_errors() {
    let text = r#"{"track": {"f": 0, "p": 1, "x": 0.5, "y": 0.5}}
{"track": {"f": 0, "p": 1, "x": 0.5, "y": 0.5}
{"track": {"f": 1.0, "p": 1, "x": 0.5, "y": 0.5}}
{"track": {"f": 1, "p": -4, "x": 0.5, "y": 0.5}}
{"track": {"f": 1, "p": 4, "y": 0.5}}
{"track": {"f": 1, "p": 4, "x": "0.5", "y": 0.5}}
{"track": {"f": 1, "p": 4, "x": 1e39, "y": 0.5}}
{"person": {"f": 1, "p": 4, "x": 0.5, "y": 0.5}}
{"track": {"f": 1, "p": 4, "x": 0.5, "y": 0.5}, "scene": {"id": 0, "p": 4, "s": 0, "e": 20}}
[1, 2]
{"scene": {"id": 0, "p": 4, "s": 30, "e": 20}}
{"scene": {"id": 1, "p": 4, "s": 0}}
{"track": 7}"#;
    let err = tracks::parse_trajnet(text, "lcas.ndjson").unwrap_err();
    let (what, list) = problems(err);
    assert_eq!(what, "lcas.ndjson");
    assert!(
        list[0].starts_with("lcas.ndjson line 2: not valid JSON: "),
        "{}",
        list[0]
    );
    let single = "expected an object with the single key \"track\" or \"scene\"";
    assert_eq!(
        list[1..],
        [
            "lcas.ndjson line 3: track f is not an integer: 1.0".to_string(),
            "lcas.ndjson line 4: track p is negative: -4".to_string(),
            "lcas.ndjson line 5: track has no \"x\"".to_string(),
            "lcas.ndjson line 6: track x is not a number: \"0.5\"".to_string(),
            "lcas.ndjson line 7: track x is not finite as f32: 1e39".to_string(),
            format!("lcas.ndjson line 8: {single}"),
            format!("lcas.ndjson line 9: {single}"),
            format!("lcas.ndjson line 10: {single}"),
            "lcas.ndjson line 11: scene starts after it ends: s = 30 > e = 20".to_string(),
            "lcas.ndjson line 12: scene has no \"e\"".to_string(),
            "lcas.ndjson line 13: track has no \"f\"".to_string(),
            "lcas.ndjson line 13: track has no \"p\"".to_string(),
            "lcas.ndjson line 13: track has no \"x\"".to_string(),
            "lcas.ndjson line 13: track has no \"y\"".to_string(),
        ]
    );
    let (_, list) = problems(tracks::parse_trajnet("\r\n\r\n", "lcas.ndjson").unwrap_err());
    assert_eq!(list, ["lcas.ndjson: file is empty: no lines"]);
}

// ------------------------------------------------------------------ DUT

const PED_HEADER: &str = "id,frame,label,x_est,y_est,vx_est,vy_est\n";
const VEH_HEADER: &str = "id,frame,label,x_est,y_est,psi_est,vel_est\n";

#[test]
fn dut_round_trip() {
    let ped = format!("{PED_HEADER}0,1,ped,5.5,7.75,3.0,-4.0\r\n1,2,ped,6.0,10.0,0.0,1.0\n");
    let veh = format!("{VEH_HEADER}\n0,22,veh,12.5,3.625,1.6438917205750274,3.342723112832205\n");
    let table = tracks::parse_dut(&ped, "p.csv", &veh, "v.csv").unwrap();
    assert_eq!(table.source, "p.csv + v.csv");
    let yaw0 = (-4.0f64).atan2(3.0) as f32;
    let (ped, car) = (AgentClass::Pedestrian, AgentClass::Car);
    let (v2, yaw2) = (f32_of("3.342723112832205"), f32_of("1.6438917205750274"));
    let want = vec![
        posed(1.0 / DUT_FPS, 0, ped, 5.5, 7.75, Some(5.0), Some(yaw0)),
        posed(2.0 / DUT_FPS, 1, ped, 6.0, 10.0, Some(1.0), Some(FRAC_PI_2)),
        posed(
            22.0 / 23.976,
            DUT_VEHICLE_ID_OFFSET,
            car,
            12.5,
            3.625,
            Some(v2),
            Some(yaw2),
        ),
    ];
    assert_eq!(table.rows, want);
    assert_eq!(table.track_ids(), vec![0, 1, 1_000_000]);

    // Header-only files are valid and empty.
    let empty = tracks::parse_dut(PED_HEADER, "p.csv", VEH_HEADER, "v.csv").unwrap();
    assert!(empty.rows.is_empty());
}

#[test]
fn dut_errors_name_their_file() {
    let ped = format!(
        "{PED_HEADER}0,1,ped,5.5,7.75,3.0,-4.0\n\
         1000000,1,ped,0,0,0,0\n\
         2,1.0,ped,0,0,0,0\n\
         2,1,,0,0,0,0\n\
         2,1,ped,0,0,1e308,1e308\n\
         -1,1,ped,0,0,0,0\n\
         2,1,ped,0,0,0\n"
    );
    let veh = "id,frame,label,x_est,y_est,vel_est,psi_est\n\
               18446744073709551615,1,veh,0,0,0,0\n\
               0,1,veh,0,0,x,y\n";
    let err = tracks::parse_dut(&ped, "d/p.csv", veh, "d/v.csv").unwrap_err();
    let (what, list) = problems(err);
    assert_eq!(what, "d/p.csv + d/v.csv");
    assert_eq!(
        list,
        [
            "p.csv line 3: pedestrian id 1000000 is not below 1000000, \
             the offset that keeps vehicle ids apart",
            "p.csv line 4: frame is not an integer: \"1.0\"",
            "p.csv line 5: label is empty",
            "p.csv line 6: speed |(vx_est, vy_est)| is not finite as f32: 1.4142135623730951e308",
            "p.csv line 7: id is negative: \"-1\"",
            "p.csv line 8: expected 7 columns, found 6",
            "v.csv line 1: wrong header: expected \
             `id,frame,label,x_est,y_est,psi_est,vel_est`, \
             found `id,frame,label,x_est,y_est,vel_est,psi_est`",
            "v.csv line 2: id 18446744073709551615 is too large to offset by 1000000",
            "v.csv line 3: psi_est is not a number: \"x\"",
            "v.csv line 3: vel_est is not a number: \"y\"",
        ]
    );
    let (_, list) = problems(tracks::parse_dut(PED_HEADER, "p.csv", "", "v.csv").unwrap_err());
    assert_eq!(
        list,
        ["v.csv: file is empty: no header `id,frame,label,x_est,y_est,psi_est,vel_est`"]
    );
}

// ---------------------------------------------------------- file errors

/// A fresh path in the temp directory, unique to this process and `name`.
fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("streetcross-tracks-{}-{name}", std::process::id()))
}

#[test]
fn missing_file_is_an_io_error_with_the_path() {
    let path = temp_path("does-not-exist.csv");
    type Reader = fn(&Path) -> streetcross::Result<()>;
    let readers: [Reader; 4] = [
        |p| tracks::read_csv(p).map(drop),
        |p| tracks::read_social_gan(p, SOCIAL_GAN_FPS).map(drop),
        |p| tracks::read_trajnet(p).map(drop),
        |p| tracks::read_dut(p, p).map(drop),
    ];
    for read in readers {
        match read(&path).unwrap_err() {
            Error::Io { path: p, source } => {
                assert_eq!(p, path);
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("expected Error::Io, got {other:?}"),
        }
    }
}

#[test]
fn files_are_read_and_checked() {
    let path = temp_path("tracks.csv");
    std::fs::write(&path, csv("0,1,ped,1,2,,\n")).unwrap();
    let table = tracks::read_csv(&path).unwrap();
    assert_eq!(table.source, path.display().to_string());
    assert_eq!(table.rows, [row(0.0, 1, AgentClass::Pedestrian, 1.0, 2.0)]);

    // Not UTF-8: an Invalid naming the line.
    std::fs::write(&path, b"t,track_id,class,x,y,v,yaw\n0,1,p\xffd,1,2,,\n").unwrap();
    let (what, list) = problems(tracks::read_csv(&path).unwrap_err());
    std::fs::remove_file(&path).unwrap();
    assert_eq!(what, path.display().to_string());
    let name = path.file_name().unwrap().to_str().unwrap();
    assert_eq!(
        list,
        [format!("{name} line 2: not UTF-8 text (byte offset 32)")]
    );
}

// ------------------------------------------------------------ real data

fn data_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: ../shared/data not present");
        None
    }
}

fn distinct_frames(table: &TrackTable) -> usize {
    table.times().len()
}

#[test]
fn real_eth_ucy_files() {
    let Some(data) = data_dir() else { return };
    let eth_ucy = data.join("eth_ucy");

    // (file, rows, pedestrians, distinct frames, first frame, last frame)
    let cases = [
        ("eth/test/biwi_eth.txt", 5492, 360, 876, 780.0, 12380.0),
        ("hotel/test/biwi_hotel.txt", 6543, 389, 1168, 0.0, 18060.0),
        ("zara1/test/crowds_zara01.txt", 5153, 148, 872, 0.0, 9010.0),
        ("univ/test/students001.txt", 21813, 415, 444, 0.0, 4430.0),
    ];
    for (file, rows, peds, frames, first, last) in cases {
        let table = tracks::read_social_gan(&eth_ucy.join(file), SOCIAL_GAN_FPS).unwrap();
        assert_eq!(table.rows.len(), rows, "{file}");
        assert_eq!(table.track_ids().len(), peds, "{file}");
        assert_eq!(distinct_frames(&table), frames, "{file}");
        let times = table.times();
        assert_eq!(times[0], first / SOCIAL_GAN_FPS, "{file}");
        assert_eq!(*times.last().unwrap(), last / SOCIAL_GAN_FPS, "{file}");
        assert!(
            table
                .rows
                .iter()
                .all(|r| r.detection.class == AgentClass::Pedestrian && r.detection.v.is_none())
        );
    }

    // The trap, on real files: the integer-frame test file is exactly its
    // float-frame train + val files concatenated.
    for (test, train, val) in [
        (
            "eth/test/biwi_eth.txt",
            "hotel/train/biwi_eth_train.txt",
            "hotel/val/biwi_eth_val.txt",
        ),
        (
            "hotel/test/biwi_hotel.txt",
            "eth/train/biwi_hotel_train.txt",
            "eth/val/biwi_hotel_val.txt",
        ),
    ] {
        let whole = tracks::read_social_gan(&eth_ucy.join(test), SOCIAL_GAN_FPS).unwrap();
        let mut parts = tracks::read_social_gan(&eth_ucy.join(train), SOCIAL_GAN_FPS)
            .unwrap()
            .rows;
        parts.extend(
            tracks::read_social_gan(&eth_ucy.join(val), SOCIAL_GAN_FPS)
                .unwrap()
                .rows,
        );
        assert_eq!(whole.rows, parts, "{test}");
    }

    // The detections feed the window builder: 8 frames at 0.4 s.
    let table =
        tracks::read_social_gan(&eth_ucy.join("eth/test/biwi_eth.txt"), SOCIAL_GAN_FPS).unwrap();
    let window = WindowBuilder::new(64, 8, Profile::Pose)
        .unwrap()
        .build_latest(&table.rows)
        .unwrap();
    assert!(window.mask.iter().any(|&m| m != 0.0));
}

#[test]
fn real_lcas_trajnet() {
    let Some(data) = data_dir() else { return };
    let (table, scenes) = tracks::read_trajnet(&data.join("lcas/trajnetpp/lcas.ndjson")).unwrap();
    assert_eq!(table.rows.len(), 9610);
    assert_eq!(scenes.len(), 889);
    assert_eq!(table.track_ids().len(), 304);
    assert_eq!(distinct_frames(&table), 903);
    assert_eq!(table.times()[0], 0.0);
    assert_eq!(*table.times().last().unwrap(), 906.0 / 2.5);
    assert!(scenes.iter().all(|s| s.end - s.start == 20));
    let ids = table.track_ids();
    assert!(scenes.iter().all(|s| ids.binary_search(&s.primary).is_ok()));
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for r in &table.rows {
        lo = lo.min(r.detection.x);
        hi = hi.max(r.detection.x);
    }
    assert_eq!((lo, hi), (-21.28, 26.93));
}

#[test]
fn real_dut_clip() {
    let Some(data) = data_dir() else { return };
    let dir = data.join("dut/trajectories_filtered");
    let table = tracks::read_dut(
        &dir.join("intersection_01_traj_ped_filtered.csv"),
        &dir.join("intersection_01_traj_veh_filtered.csv"),
    )
    .unwrap();
    let (peds, vehs): (Vec<&TimedDetection>, Vec<&TimedDetection>) = table
        .rows
        .iter()
        .partition(|r| r.detection.class == AgentClass::Pedestrian);
    assert_eq!((peds.len(), vehs.len()), (1750, 290));
    assert!(vehs.iter().all(|r| r.detection.class == AgentClass::Car));
    let ids = table.track_ids();
    assert_eq!(ids.len(), 15);
    assert_eq!(
        ids.iter().filter(|&&id| id < DUT_VEHICLE_ID_OFFSET).count(),
        13
    );
    assert_eq!(
        ids.iter()
            .filter(|&&id| id >= DUT_VEHICLE_ID_OFFSET)
            .count(),
        2
    );
    assert!(
        table
            .rows
            .iter()
            .all(|r| r.detection.v.is_some() && r.detection.yaw.is_some())
    );
    let times = table.times();
    assert_eq!(times[0], 1.0 / DUT_FPS);
    assert_eq!(*times.last().unwrap(), 262.0 / DUT_FPS);
    // The README's first vehicle row: frame 22, psi 1.6438..., vel 3.3427...
    let first_veh = vehs[0];
    assert_eq!(first_veh.detection.track_id, DUT_VEHICLE_ID_OFFSET);
    assert_eq!(first_veh.t, 22.0 / DUT_FPS);
    assert_eq!(first_veh.detection.yaw, Some(f32_of("1.6438917205750274")));
    assert_eq!(first_veh.detection.v, Some(f32_of("3.342723112832205")));
}

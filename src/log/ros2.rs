//! ROS 2 bags in MCAP storage: CDR-encoded `nav_msgs/msg/Odometry` (state) and
//! `ackermann_msgs/msg/AckermannDriveStamped` (control), and rosbag2 directories.
//!
//! Mapping (LOG_FORMAT.md §3): `pose.pose.position.x/y -> x/y`; the yaw of
//! `pose.pose.orientation` `-> psi`; `twist.twist.linear.x/y -> vx/vy` (child frame = body);
//! `twist.twist.angular.z -> yaw_rate`; `header.stamp -> t`; `drive.steering_angle -> steer`;
//! `drive.acceleration -> accel_cmd` (both float32 on the wire).
//!
//! The yaw of a unit quaternion `(x, y, z, w)` is
//! `psi = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))`.
//!
//! Decoding uses the `cdr` crate with serde structs of exactly these types. Its string reader
//! allocates the declared length before checking it against the input, so a corrupt length
//! field could ask for 4 GiB: [`check_strings`] walks the (fixed) string positions first and
//! refuses lengths that overrun the message.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::LogError;
use super::raw::{ControlSample, StateSample};

/// Default state topic of a ROS 2 bag.
pub const ODOM_TOPIC: &str = "/odom";
/// Default control topic of a ROS 2 bag.
pub const CMD_TOPIC: &str = "/cmd";
/// Type name of the state messages.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// Type name of the control messages.
pub const ACKERMANN: &str = "ackermann_msgs/msg/AckermannDriveStamped";

/// Maps ROS 1 style names (`nav_msgs/Odometry`) to ROS 2 ones.
pub fn normalise_type(name: &str) -> &str {
    match name {
        "nav_msgs/msg/Odometry" | "nav_msgs/Odometry" => ODOMETRY,
        "ackermann_msgs/msg/AckermannDriveStamped" | "ackermann_msgs/AckermannDriveStamped" => {
            ACKERMANN
        }
        other => other,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Pose {
    position: Vector3,
    orientation: Quaternion,
}

// serde derives arrays only up to 32 elements: float64[36] is declared as 6x6 (same bytes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct PoseWithCovariance {
    pose: Pose,
    covariance: [[f64; 6]; 6],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Twist {
    linear: Vector3,
    angular: Vector3,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct TwistWithCovariance {
    twist: Twist,
    covariance: [[f64; 6]; 6],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Odometry {
    header: Header,
    child_frame_id: String,
    pose: PoseWithCovariance,
    twist: TwistWithCovariance,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct AckermannDrive {
    steering_angle: f32,
    steering_angle_velocity: f32,
    speed: f32,
    acceleration: f32,
    jerk: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct AckermannDriveStamped {
    header: Header,
    drive: AckermannDrive,
}

/// Checks the encapsulation header and that `strings` consecutive CDR strings starting at
/// payload offset 8 (after `builtin_interfaces/Time`) fit in the message.
fn check_strings(data: &[u8], strings: usize) -> Result<(), String> {
    if data.len() < 4 {
        return Err(format!(
            "{} bytes, shorter than the CDR encapsulation header",
            data.len()
        ));
    }
    let little = match data[1] {
        0 | 2 => false,
        1 | 3 => true,
        k => {
            return Err(format!(
                "unknown CDR encapsulation kind {k} (expected 0 or 1)"
            ));
        }
    };
    let payload = &data[4..];
    let mut pos = 8usize;
    for _ in 0..strings {
        pos = pos.next_multiple_of(4);
        let bytes: [u8; 4] = payload
            .get(pos..pos + 4)
            .and_then(|b| b.try_into().ok())
            .ok_or_else(|| "message ends inside its header".to_string())?;
        let len = if little {
            u32::from_le_bytes(bytes)
        } else {
            u32::from_be_bytes(bytes)
        } as usize;
        pos += 4;
        if len > payload.len().saturating_sub(pos) {
            return Err(format!(
                "a string of {len} bytes overruns the {}-byte message",
                data.len()
            ));
        }
        pos += len;
    }
    Ok(())
}

fn stamp_s(t: Time) -> f64 {
    t.sec as f64 + t.nanosec as f64 * 1e-9
}

/// Yaw (rad) of a quaternion.
pub fn yaw_of(x: f64, y: f64, z: f64, w: f64) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Decodes a CDR `nav_msgs/msg/Odometry` into a state sample.
pub fn decode_odometry(data: &[u8]) -> Result<StateSample, String> {
    check_strings(data, 2)?;
    let m: Odometry =
        cdr::deserialize(data).map_err(|e| format!("not a CDR nav_msgs/msg/Odometry: {e}"))?;
    let q = m.pose.pose.orientation;
    Ok(StateSample {
        t: stamp_s(m.header.stamp),
        x: m.pose.pose.position.x,
        y: m.pose.pose.position.y,
        psi: yaw_of(q.x, q.y, q.z, q.w),
        vx: m.twist.twist.linear.x,
        vy: m.twist.twist.linear.y,
        yaw_rate: m.twist.twist.angular.z,
        ax: None,
        ay: None,
    })
}

/// Decodes a CDR `ackermann_msgs/msg/AckermannDriveStamped` into a control sample.
pub fn decode_ackermann(data: &[u8]) -> Result<ControlSample, String> {
    check_strings(data, 1)?;
    let m: AckermannDriveStamped = cdr::deserialize(data)
        .map_err(|e| format!("not a CDR ackermann_msgs/msg/AckermannDriveStamped: {e}"))?;
    Ok(ControlSample {
        t: stamp_s(m.header.stamp),
        steer: m.drive.steering_angle as f64,
        accel_cmd: m.drive.acceleration as f64,
        pedal: None,
    })
}

fn time_of(t: f64) -> Time {
    let mut sec = t.floor();
    let mut nanosec = ((t - sec) * 1e9).round();
    if nanosec >= 1e9 {
        sec += 1.0;
        nanosec -= 1e9;
    }
    Time {
        sec: sec as i32,
        nanosec: nanosec as u32,
    }
}

/// Encodes a state sample as CDR `nav_msgs/msg/Odometry` (little-endian, frame `map`,
/// child frame `base_link`, zero covariances).
pub fn encode_odometry(s: &StateSample) -> Vec<u8> {
    let half = 0.5 * s.psi;
    let m = Odometry {
        header: Header {
            stamp: time_of(s.t),
            frame_id: "map".into(),
        },
        child_frame_id: "base_link".into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Vector3 {
                    x: s.x,
                    y: s.y,
                    z: 0.0,
                },
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: half.sin(),
                    w: half.cos(),
                },
            },
            covariance: [[0.0; 6]; 6],
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: Vector3 {
                    x: s.vx,
                    y: s.vy,
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: s.yaw_rate,
                },
            },
            covariance: [[0.0; 6]; 6],
        },
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).expect("CDR encoding of plain data")
}

/// Encodes a control sample as CDR `ackermann_msgs/msg/AckermannDriveStamped` (float32 on the
/// wire, so steer and accel_cmd are rounded to f32).
pub fn encode_ackermann(c: &ControlSample) -> Vec<u8> {
    let m = AckermannDriveStamped {
        header: Header {
            stamp: time_of(c.t),
            frame_id: "base_link".into(),
        },
        drive: AckermannDrive {
            steering_angle: c.steer as f32,
            steering_angle_velocity: 0.0,
            speed: 0.0,
            acceleration: c.accel_cmd as f32,
            jerk: 0.0,
        },
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).expect("CDR encoding of plain data")
}

/// `ros2msg` schema text of `nav_msgs/msg/Odometry` with its dependencies.
pub const ODOMETRY_MSG: &str = "std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/PoseWithCovariance
geometry_msgs/Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
================================================================================
MSG: geometry_msgs/TwistWithCovariance
geometry_msgs/Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
";

/// `ros2msg` schema text of `ackermann_msgs/msg/AckermannDriveStamped`.
pub const ACKERMANN_MSG: &str = "std_msgs/Header header
ackermann_msgs/AckermannDrive drive
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: ackermann_msgs/AckermannDrive
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
";

/// The `.mcap` files of a rosbag2 directory, in name order (split bags are read in turn).
pub fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, LogError> {
    let meta = dir.join("metadata.yaml");
    let mut extra = String::new();
    if let Ok(text) = std::fs::read_to_string(&meta)
        && text.contains("storage_identifier: sqlite3")
    {
        extra = " (metadata.yaml says sqlite3 storage: convert it with `ros2 bag convert` to \
                     storage `mcap`)"
            .into();
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| LogError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        if extra.is_empty() && !meta.exists() {
            extra = " and no metadata.yaml".into();
        }
        return Err(LogError::NoBag {
            path: dir.to_path_buf(),
            extra,
        });
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn odometry_round_trip_and_yaw() {
        let s = StateSample {
            t: 12.25,
            x: -3.5,
            y: 7.125,
            psi: 2.9,
            vx: 31.0,
            vy: -0.4,
            yaw_rate: 0.3,
            ax: None,
            ay: None,
        };
        let bytes = encode_odometry(&s);
        // ROS 2 little-endian CDR encapsulation (DEPENDENCIES.md).
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        let back = decode_odometry(&bytes).unwrap();
        assert_eq!(
            (back.t, back.x, back.y, back.vx, back.vy, back.yaw_rate),
            (12.25, -3.5, 7.125, 31.0, -0.4, 0.3)
        );
        // 1e-15: yaw of (0, 0, sin(psi/2), cos(psi/2)) through atan2, a few ulps of pi.
        assert!((back.psi - 2.9).abs() < 1e-15, "{}", back.psi);
        // 90 deg about z.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((yaw_of(0.0, 0.0, h, h) - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }

    #[test]
    fn ackermann_round_trip_is_f32() {
        let c = ControlSample {
            t: 1.05,
            steer: 0.1,
            accel_cmd: -3.3,
            pedal: None,
        };
        let back = decode_ackermann(&encode_ackermann(&c)).unwrap();
        assert_eq!(back.steer, 0.1f32 as f64);
        assert_eq!(back.accel_cmd, -3.3f32 as f64);
        // 1e-9: the stamp is rounded to whole nanoseconds.
        assert!((back.t - 1.05).abs() < 1e-9);
    }

    #[test]
    fn corrupt_string_length_is_an_error_not_an_allocation() {
        let mut bytes = encode_ackermann(&ControlSample {
            t: 0.0,
            steer: 0.0,
            accel_cmd: 0.0,
            pedal: None,
        });
        bytes[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = decode_ackermann(&bytes).unwrap_err();
        assert!(e.contains("overruns"), "{e}");
        assert!(decode_odometry(&bytes[..10]).is_err());
        assert!(decode_odometry(&[]).is_err());
    }
}

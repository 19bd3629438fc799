#!/usr/bin/python3
"""A robot as ROS people write one (rospy), for the interop test of `clash robot`.

Publishes a LaserScan of a 6 m x 4 m room with a doorway (angle_min = -pi, as many drivers
do), an equirectangular panorama (bgr8, as camera drivers often send), odometry and TF
(map -> odom -> base_link). It answers every move_base goal on /move_base/goal with
SUCCEEDED (without moving) and writes each goal it received to OUT as a JSON line.

usage: rospy_robot.py OUT SECONDS
"""
import json
import math
import sys

import rospy
from actionlib_msgs.msg import GoalStatus
from geometry_msgs.msg import TransformStamped
from move_base_msgs.msg import MoveBaseActionGoal, MoveBaseActionResult
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, LaserScan
from tf2_msgs.msg import TFMessage


def room_ranges(n):
    """Ranges from (0, 0) to the walls of the box x in [-2, 4], y in [-2, 2]; a doorway
    (no return) between 80 and 100 degrees."""
    out = []
    for i in range(n):
        a = -math.pi + 2 * math.pi * i / n
        c, s = math.cos(a), math.sin(a)
        ts = []
        if c > 1e-9:
            ts.append(4.0 / c)
        if c < -1e-9:
            ts.append(-2.0 / c)
        if s > 1e-9:
            ts.append(2.0 / s)
        if s < -1e-9:
            ts.append(-2.0 / s)
        deg = math.degrees(a)
        out.append(float("inf") if 80 <= deg <= 100 else min(ts))
    return out


def main():
    out_path, seconds = sys.argv[1], float(sys.argv[2])
    rospy.init_node("rospy_robot")
    scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=2)
    img_pub = rospy.Publisher("/camera/panorama", Image, queue_size=2)
    odom_pub = rospy.Publisher("/odom", Odometry, queue_size=2)
    tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=2)
    res_pub = rospy.Publisher("/move_base/result", MoveBaseActionResult, queue_size=10)
    goals = open(out_path, "w")

    def on_goal(msg):
        p = msg.goal.target_pose.pose.position
        goals.write(json.dumps({"id": msg.goal_id.id, "frame": msg.goal.target_pose.header.frame_id,
                                "x": p.x, "y": p.y, "z": p.z}) + "\n")
        goals.flush()
        r = MoveBaseActionResult()
        r.header.stamp = rospy.Time.now()
        r.status.goal_id = msg.goal_id
        r.status.status = GoalStatus.SUCCEEDED
        r.status.text = "rospy robot: reached"
        res_pub.publish(r)

    rospy.Subscriber("/move_base/goal", MoveBaseActionGoal, on_goal)
    n = 720
    scan = LaserScan()
    scan.header.frame_id = "base_link"
    scan.angle_min = -math.pi
    scan.angle_increment = 2 * math.pi / n
    scan.angle_max = scan.angle_min + scan.angle_increment * (n - 1)
    scan.range_min = 0.1
    scan.range_max = 12.0
    scan.ranges = room_ranges(n)
    w, h = 512, 256
    img = Image()
    img.header.frame_id = "base_link"
    img.width, img.height, img.encoding, img.step = w, h, "bgr8", w * 3
    row = bytearray()
    for x in range(w):
        row += bytes([(x * 255) // w, 128, 255 - (x * 255) // w])
    img.data = bytes(row) * h
    rate = rospy.Rate(10)
    end = rospy.Time.now() + rospy.Duration(seconds)
    while not rospy.is_shutdown() and rospy.Time.now() < end:
        now = rospy.Time.now()
        scan.header.stamp = now
        img.header.stamp = now
        scan_pub.publish(scan)
        img_pub.publish(img)
        od = Odometry()
        od.header.stamp = now
        od.header.frame_id = "odom"
        od.child_frame_id = "base_link"
        od.pose.pose.orientation.w = 1.0
        odom_pub.publish(od)
        tfs = []
        for parent, child in (("map", "odom"), ("odom", "base_link")):
            t = TransformStamped()
            t.header.stamp = now
            t.header.frame_id = parent
            t.child_frame_id = child
            t.transform.rotation.w = 1.0
            tfs.append(t)
        tf_pub.publish(TFMessage(tfs))
        rate.sleep()
    goals.close()


if __name__ == "__main__":
    main()

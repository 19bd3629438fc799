#!/usr/bin/python3
"""A glitching driver, for the robustness test of `clash robot`: publishes malformed
LaserScans on /scan and malformed Images on /camera/panorama, stamped now, beside the valid
ones of `clash robot-sim`, until it is killed.

Scans: no ranges, zero, NaN and negative (against angle_min -> angle_max) increments, an
increment that sweeps many turns, range_max below range_min, 200 000 NaN ranges.
Images: data shorter than height x step, an unknown encoding, zero width, a step shorter
than a row.

usage: inject_malformed.py RATE_HZ
"""
import math
import sys

import rospy
from sensor_msgs.msg import Image, LaserScan


def scan(angle_min, inc, ranges, range_min=0.1, range_max=10.0):
    m = LaserScan()
    m.header.stamp = rospy.Time.now()
    m.header.frame_id = "base_link"
    m.angle_min = angle_min
    m.angle_max = angle_min + abs(inc) * max(len(ranges) - 1, 0)
    m.angle_increment = inc
    m.range_min, m.range_max = range_min, range_max
    m.ranges = ranges
    return m


def image(width, height, encoding, step, data_len):
    m = Image()
    m.header.stamp = rospy.Time.now()
    m.header.frame_id = "base_link"
    m.width, m.height, m.encoding, m.step = width, height, encoding, step
    m.data = bytes(data_len)
    return m


def main():
    rate_hz = float(sys.argv[1])
    rospy.init_node("glitching_driver")
    scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=2)
    img_pub = rospy.Publisher("/camera/panorama", Image, queue_size=2)
    full = 2 * math.pi / 360
    scans = [
        lambda: scan(0.0, full, []),
        lambda: scan(0.0, 0.0, [2.0] * 360),
        lambda: scan(0.0, float("nan"), [2.0] * 360),
        lambda: scan(0.0, -full, [2.0] * 360),
        lambda: scan(0.0, 1.0, [2.0] * 360),
        lambda: scan(0.0, full, [2.0] * 360, range_min=5.0, range_max=1.0),
        lambda: scan(0.0, 2 * math.pi / 200000, [float("nan")] * 200000),
    ]
    images = [
        lambda: image(512, 256, "rgb8", 512 * 3, 512 * 3 * 100),
        lambda: image(512, 256, "yuv422_weird", 512 * 2, 512 * 2 * 256),
        lambda: image(0, 256, "rgb8", 0, 0),
        lambda: image(512, 256, "rgb8", 100, 512 * 3 * 256),
    ]
    rate = rospy.Rate(rate_hz)
    k = 0
    while not rospy.is_shutdown():
        scan_pub.publish(scans[k % len(scans)]())
        img_pub.publish(images[k % len(images)]())
        k += 1
        rate.sleep()


if __name__ == "__main__":
    main()

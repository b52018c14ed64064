"""Timing benchmarks (issue 5).

``floor``        three bare rclpy relay processes: the lowest latency the
                 plant -> observer -> controller -> plant ring can have here.
``stats``        percentile/summary helpers shared with the graph benchmark.
``experiments``  in-process micro-benchmarks (message cost, composed hops).
"""

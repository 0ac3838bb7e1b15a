"""The bench wing: latency, sweeps, throughput and real-time replay of the pipeline (thesis chapter 4), and the results page."""

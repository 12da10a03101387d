"""The runtime loop: frames in, perception, memory, policy, safety gate, motion out, every stage timed."""

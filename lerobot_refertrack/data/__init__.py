"""Data tools: expert collection and Refer-QA synthesis into LeRobotDatasets, and their co-training mix."""

"""The library behind the evaluation front ends: missions flown in process over seeds (missions.py), the
paper's success-rate and travel-time study (study.py), where a study's missions fly (runners.py), and
the progress bar they share (progress.py). launch/evaluate.py is its command line."""

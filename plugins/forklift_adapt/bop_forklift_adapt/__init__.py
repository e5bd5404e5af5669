"""The ADAPT articulated forklift (paper section 5.1.1) as a Build on Priors platform."""

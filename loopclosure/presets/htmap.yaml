# HTMap as published (Garcia-Fidalgo & Ortiz 2017) with the 2023 study's filter corrections, for
# reproductions and comparisons. Each key below is where the defaults differ, and why they do.
detector:
  # a fixed threshold per descriptor; the default measures it on the sequence (loopclosure.continuity)
  t_nn: descriptor
  # each location's running descriptor; the default compares with its nearest image, which finds a
  # revisit whose location's mean has drifted
  location_distance: descriptor
  # every location above t_llc is searched; the default searches the three most similar
  max_proposals: null
  # only the global descriptor proposes locations; the default also searches the one whose bag of
  # the index's shared words is most like the frame's
  word_proposals: 0
  # every loop on one frame's evidence; the default also accepts weaker matches that consecutive
  # frames agree on (loopclosure.consistency)
  consistency: false
  # only the filter's most probable image is verified
  verify_best_scored: false
  verify_neighbours: 0
  # the fundamental matrix with a fixed 3-pixel threshold; the default scales the threshold with
  # the image and uses the essential matrix where the intrinsics are known
  geometry: fundamental
  ransac_threshold: 3.0
  # HTMap ignores the most recent 300 frames (20-30 s of a 10-15 Hz camera); the automatic window
  # (20 s at a known frame rate) is kept here so a short sequence still has candidates
matcher:
  name: bruteforce
  options:
    # every ratio-test match; the default keeps only mutual nearest neighbours
    mutual: false
features:
  name: orb
  options:
    # ORB as configured, on the image as it is; the default enlarges small images and lowers the
    # FAST threshold on weakly textured ones
    min_side: 0
    min_fast_threshold: null

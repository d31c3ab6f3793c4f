# Long sequences from a 10-15 Hz camera (tens of thousands of frames): the per-frame cost nearly
# stops growing with the map, at a recall close to that of searching every image.
detector:
  # the mean of every member image: a long location's descriptor does not drift to its newest images
  location_update: members
  # small locations (20 s at 10 Hz): a proposal costs 200 images' search, not 500
  max_location_images: 200
  # a location is as near as its nearest image old enough to be a candidate: a 20 s location's
  # mean blurs the stretch it covers, one of its images matches the place
  location_distance: nearest_image
  # the nearest images are found by their distance to every image: an HNSW graph (hnsw) finds
  # them in 0.15 ms instead of 1 ms at 50,000 images, but inserting each image into it costs about
  # as much again, so up to 50,000 images it gains nothing (docs/scale.md)
  nearest_image_search: exact
  # the three locations most similar to the frame are searched, however many pass t_llc,
  max_proposals: 3
  # and the two whose best images share the most fine words with the frame: they find revisits
  # the global descriptor ranks low, more of them than the locations' bags of coarse words did,
  # with fewer images searched (first 10,000 frames: 82 / 266 loops missed on seeds 0 / 7, against
  # 93 / 283 with two proposals by bags of words, the same false loops; docs/scale.md)
  image_word_proposals: 2
  word_proposals: 0
  # a shared fine word counts only where the two descriptors' first 64 bits differ in at most 12
  # (Hamming embedding: look-alike facades fall between the same centroids, the same corner keeps
  # its bits), and each of the frame's descriptors also looks its pair of words up reversed
  image_word_max_hamming: 12
  image_word_assignments: 2
  # the proposed locations' images are scored for the filter by those fine words, not searched
  # again in an index per location: the search and the indexes' memory go (about 9 ms a frame
  # and 540 MB at 21,815 images), at the recall of the searched indexes (docs/scale.md)
  image_search: image_words
  # and those holding the filter's peak image and the five after it: a revisit being tracked
  # goes on where the global descriptor alone would not propose it
  follow_belief: 5
  # the filter's two most probable images are verified, the second when the first is not a loop:
  # on all 21,815 frames of two drives 18 / 9 more loops found, 6 fewer / 4 more false ones
  # (docs/scale.md)
  verify_candidates: 2
index:
  name: obindex-ivf
  options:
    # where the locations' indexes are searched (--set image_search=index): four of the 1024 word
    # lists probed per descriptor instead of eight, half the search, and recall within 0.005 of
    # eight's on a 5,000-frame drive
    nprobe: 4

# The chapter's scheme exactly, to reproduce its figures (section 6, Fig. 4): its algebraic identifier
# alone (omega latched at 0.2 s, F0 and the phase 0.1 s later) and the certainty-equivalence flatness law of
# eq. (23). Every other value is the default, the same plant and scenario as config/avc.yaml.
#   avc sim --params-file config/chapter.yaml      (or: make chapter)
#   avc run --params-file config/chapter.yaml
# Section 6 with exact sensing: omega error 1e-10 at 50 ms, a steady x1 error of 1.51 um, 78.9 dB.
# The robust path of config/avc.yaml: 0.0007 um, 146 dB on the same run (docs/robustness.md).

/**/identifier_node:
  ros__parameters:
    method: algebraic         # section 4: the chapter's algebraic identifier, latched

/**/controller_node:
  ros__parameters:
    scheme: chapter           # eq. (23): the flatness law with the latched estimate fed forward

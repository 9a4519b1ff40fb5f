# The chapter's section 6 scenario: the true plant equal to the model (Table 1), exact sensing,
# f = 2 sin(12 t) N. Run: avc sweep config/scenarios/nominal.yaml (format: README.md here).
base: ../avc.yaml
duration: 20.0
sets:
  nominal:
    description: true plant = model, exact sensing

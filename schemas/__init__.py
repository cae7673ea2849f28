"""JSON Schemas shipped with ergoplan (job spec, plan manifest)."""

//! Dry-run exports: plan.json, .waypoints, .plan, CSVs, GeoJSON, SVG.

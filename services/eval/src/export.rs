//! `vg graph export DIR --format json|dot|graphml [--out F]`: a learnt graph's nodes,
//! links and non-links in formats other tools read. JSON is networkx's node-link form
//! (`networkx.node_link_graph(data, edges="links")`), DOT is Graphviz's, GraphML carries
//! the same flat attributes. Pose attributes are absent where a node has none recorded,
//! `rule` where the graph does not say which rule took the snapshot.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;
use vg_graph::{EdgeKind, SnapshotRule, ViewGraph};

use crate::harness::RING;
use vg_node::process::input;

/// An export format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// networkx node-link JSON.
    Json,
    /// Graphviz DOT.
    Dot,
    /// GraphML.
    Graphml,
}

/// One node as exported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeOut {
    /// Node id.
    pub id: u64,
    /// Its component (the smallest node id in it).
    pub component: u64,
    /// When the snapshot was taken, s.
    pub t_s: f64,
    /// Recorded position, m (evaluation only; absent on hardware).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x_m: Option<f64>,
    /// Recorded position, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y_m: Option<f64>,
    /// Recorded heading, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// The rule that took the snapshot: `all_far`, `learned_far` or `reanchor`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rule: Option<&'static str>,
}

/// One edge as exported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EdgeOut {
    /// One end.
    pub source: u64,
    /// The other end.
    pub target: u64,
    /// `link` or `nonlink`.
    pub kind: &'static str,
}

/// The node-link document.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeLink {
    /// Always false: links work both ways.
    pub directed: bool,
    /// Always false.
    pub multigraph: bool,
    /// Graph attributes (none).
    pub graph: serde_json::Map<String, serde_json::Value>,
    /// The nodes.
    pub nodes: Vec<NodeOut>,
    /// Links and non-links.
    pub links: Vec<EdgeOut>,
}

/// The graph as a node-link document.
pub fn node_link(graph: &ViewGraph) -> NodeLink {
    let components = graph.components();
    let nodes = graph
        .nodes()
        .map(|n| NodeOut {
            id: n.id,
            component: components.get(n.id as usize).copied().unwrap_or(n.id),
            t_s: n.t_s,
            x_m: n.pose.map(|p| p[0]),
            y_m: n.pose.map(|p| p[1]),
            heading_deg: n.pose.map(|p| p[2].to_degrees()),
            rule: graph.rule(n.id).map(SnapshotRule::name),
        })
        .collect();
    let links = graph
        .edges()
        .map(|&(a, b, kind)| EdgeOut {
            source: a,
            target: b,
            kind: match kind {
                EdgeKind::Link => "link",
                EdgeKind::NonLink => "nonlink",
            },
        })
        .collect();
    NodeLink {
        directed: false,
        multigraph: false,
        graph: serde_json::Map::new(),
        nodes,
        links,
    }
}

/// The graph in `format`, as text.
pub fn render(graph: &ViewGraph, format: Format) -> Result<String> {
    let doc = node_link(graph);
    let attrs = |n: &NodeOut| {
        let mut a: Vec<(&str, String)> = vec![
            ("component", n.component.to_string()),
            ("t_s", n.t_s.to_string()),
        ];
        for (k, v) in [
            ("x_m", n.x_m),
            ("y_m", n.y_m),
            ("heading_deg", n.heading_deg),
        ] {
            if let Some(v) = v {
                a.push((k, v.to_string()));
            }
        }
        if let Some(rule) = n.rule {
            a.push(("rule", rule.to_owned()));
        }
        a
    };
    Ok(match format {
        Format::Json => serde_json::to_string_pretty(&doc)? + "\n",
        Format::Dot => {
            let mut s = String::from("graph viewgraph {\n");
            for n in &doc.nodes {
                let a: Vec<String> = attrs(n)
                    .iter()
                    .map(|(k, v)| format!("{k}=\"{v}\""))
                    .collect();
                writeln!(s, "  {} [{}];", n.id, a.join(", "))?;
            }
            for e in &doc.links {
                let style = if e.kind == "link" {
                    ""
                } else {
                    ", style=dashed"
                };
                writeln!(
                    s,
                    "  {} -- {} [kind=\"{}\"{style}];",
                    e.source, e.target, e.kind
                )?;
            }
            s.push_str("}\n");
            s
        }
        Format::Graphml => {
            let mut s = String::from(
                "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
                 <graphml xmlns=\"http://graphml.graphdrawing.org/xmlns\">\n",
            );
            for (id, ty) in [
                ("component", "long"),
                ("t_s", "double"),
                ("x_m", "double"),
                ("y_m", "double"),
                ("heading_deg", "double"),
                ("rule", "string"),
            ] {
                writeln!(
                    s,
                    "  <key id=\"{id}\" for=\"node\" attr.name=\"{id}\" attr.type=\"{ty}\"/>"
                )?;
            }
            s.push_str(
                "  <key id=\"kind\" for=\"edge\" attr.name=\"kind\" attr.type=\"string\"/>\n\
                 \x20 <graph id=\"viewgraph\" edgedefault=\"undirected\">\n",
            );
            for n in &doc.nodes {
                writeln!(s, "    <node id=\"{}\">", n.id)?;
                for (k, v) in attrs(n) {
                    writeln!(s, "      <data key=\"{k}\">{v}</data>")?;
                }
                s.push_str("    </node>\n");
            }
            for e in &doc.links {
                writeln!(
                    s,
                    "    <edge source=\"{}\" target=\"{}\"><data key=\"kind\">{}</data></edge>",
                    e.source, e.target, e.kind
                )?;
            }
            s.push_str("  </graph>\n</graphml>\n");
            s
        }
    })
}

/// `vg graph export`: reads DIR/graph.bin and writes it in `format` to `out` (stdout
/// without one).
pub fn export(dir: &Path, format: Format, out: Option<&Path>) -> Result<()> {
    let file = dir.join("graph.bin");
    let graph = ViewGraph::load(&file, RING).map_err(|e| input(e.to_string()))?;
    let text = render(&graph, format)?;
    match out {
        Some(path) => vg_interfaces::codec::write_atomic(path, text.as_bytes())
            .map_err(|e| input(format!("{}: cannot write: {e}", path.display())))?,
        None => print!("{text}"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph() -> ViewGraph {
        let mut g = ViewGraph::new(4);
        let r = [0.0f32, 1.0, 0.5, 0.2];
        g.add_node(&r, 1.0, Some([0.1, 0.2, 0.0])).expect("node");
        g.add_node(&r, 2.0, None).expect("node");
        g.add_node(&r, 3.0, Some([0.3, 0.4, std::f64::consts::FRAC_PI_2]))
            .expect("node");
        g.add_edge(0, 1, EdgeKind::Link).expect("edge");
        g.add_edge(1, 2, EdgeKind::NonLink).expect("edge");
        g.set_rule(0, SnapshotRule::AllFar).expect("rule");
        g.set_rule(2, SnapshotRule::Reanchor).expect("rule");
        g
    }

    #[test]
    fn node_link_json_has_networkx_keys_and_omits_unrecorded_poses() {
        let v: serde_json::Value =
            serde_json::from_str(&render(&graph(), Format::Json).expect("json")).expect("parse");
        assert_eq!(v["directed"], false);
        assert_eq!(v["multigraph"], false);
        assert!(v["graph"].is_object());
        let nodes = v["nodes"].as_array().expect("nodes");
        assert_eq!(nodes.len(), 3);
        assert_eq!(nodes[0]["x_m"], 0.1);
        assert!(nodes[1].get("x_m").is_none(), "no pose recorded: no x_m");
        assert_eq!(nodes[2]["heading_deg"], 90.0);
        assert_eq!(nodes[2]["component"], 2, "a non-link joins nothing");
        assert_eq!(nodes[0]["rule"], "all_far");
        assert!(nodes[1].get("rule").is_none(), "no rule recorded: no rule");
        assert_eq!(nodes[2]["rule"], "reanchor");
        let links = v["links"].as_array().expect("links");
        assert_eq!(links[0]["kind"], "link");
        assert_eq!(links[1]["kind"], "nonlink");
    }

    #[test]
    fn dot_and_graphml_name_every_node_and_edge() {
        let dot = render(&graph(), Format::Dot).expect("dot");
        assert!(dot.starts_with("graph viewgraph {"));
        assert!(dot.contains("0 -- 1 [kind=\"link\"]"));
        assert!(dot.contains("1 -- 2 [kind=\"nonlink\", style=dashed]"));
        let xml = render(&graph(), Format::Graphml).expect("graphml");
        assert_eq!(xml.matches("<node ").count(), 3);
        assert_eq!(xml.matches("<edge ").count(), 2);
        assert_eq!(xml.matches("<data key=\"rule\">").count(), 2);
        assert!(xml.contains("<data key=\"rule\">reanchor</data>"));
        assert!(dot.contains("rule=\"all_far\""));
    }
}

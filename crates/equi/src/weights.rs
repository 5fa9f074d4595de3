//! Saving and loading network weights as safetensors.
//!
//! A file holds every variable of a `tch::nn::VarStore` under its path name plus metadata:
//! `format` = "symgrasp-weights-v1" and `signature`, the network's layer-by-layer structure
//! (field types, kernel sizes, mode). Loading checks the signature first, so a file written by a
//! network with other field types is refused with a message naming the first differing layer,
//! before any variable is touched. Writes go to a temporary file that is renamed into place,
//! so an interrupted save never destroys the previous file.

use crate::error::{EquiError, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;
use tch::{nn::VarStore, Kind, Tensor};

const FORMAT: &str = "symgrasp-weights-v1";

fn werr(path: &Path, msg: impl Into<String>) -> EquiError {
    EquiError::Weights { path: path.display().to_string(), msg: msg.into() }
}

/// Writes all variables of `vs` (as f32) with `signature` (one line per layer) to `path`.
pub fn save(vs: &VarStore, signature: &[String], extra: &HashMap<String, String>, path: &Path) -> Result<()> {
    let vars = vs.variables();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(names.len());
    for name in names {
        let t = vars[name].detach().to_device(tch::Device::Cpu).to_kind(Kind::Float).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let data: Vec<f32> = Vec::<f32>::try_from(t.flatten(0, -1)).map_err(|e: tch::TchError| werr(path, e.to_string()))?;
        let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        buffers.push((name.clone(), shape, bytes));
    }
    let views: Vec<(String, TensorView)> = buffers
        .iter()
        .map(|(n, s, b)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| werr(path, e.to_string()))?;
    let mut meta = extra.clone();
    meta.insert("format".into(), FORMAT.into());
    meta.insert("signature".into(), signature.join("\n"));
    let bytes = safetensors::tensor::serialize(views, Some(meta)).map_err(|e| werr(path, e.to_string()))?;
    let tmp = path.with_extension("safetensors.partial");
    std::fs::write(&tmp, &bytes).map_err(|e| werr(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| werr(path, e.to_string()))?;
    Ok(())
}

/// Reads the metadata of a weights file without loading it.
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let bytes = std::fs::read(path).map_err(|e| werr(path, e.to_string()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| werr(path, format!("not a valid safetensors file ({e})")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Loads `path` into `vs`, after checking the format, the signature and every name and shape.
/// On any error `vs` is left unchanged.
pub fn load(vs: &mut VarStore, signature: &[String], path: &Path) -> Result<HashMap<String, String>> {
    let bytes = std::fs::read(path).map_err(|e| werr(path, e.to_string()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| werr(path, format!("not a valid safetensors file ({e})")))?;
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| werr(path, e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(werr(path, format!("not a symgrasp weights file (format {:?})", meta.get("format"))));
    }
    let file_sig: Vec<&str> = meta.get("signature").map(|s| s.lines().collect()).unwrap_or_default();
    for (i, want) in signature.iter().enumerate() {
        match file_sig.get(i) {
            Some(got) if got == want => {}
            Some(got) => return Err(werr(path, format!("network structure differs at layer {i}: file has `{got}`, network has `{want}`"))),
            None => return Err(werr(path, format!("file describes {} layers, network has {}", file_sig.len(), signature.len()))),
        }
    }
    if file_sig.len() != signature.len() {
        return Err(werr(path, format!("file describes {} layers, network has {}", file_sig.len(), signature.len())));
    }
    let mut vars = vs.variables();
    let mut staged: Vec<(Tensor, Tensor)> = Vec::with_capacity(vars.len());
    let mut names: Vec<String> = vars.keys().cloned().collect();
    names.sort();
    for name in &names {
        let view = st.tensor(name).map_err(|_| werr(path, format!("variable {name} is missing")))?;
        let var = vars.remove(name).expect("listed");
        let want: Vec<usize> = var.size().iter().map(|&d| d as usize).collect();
        if view.shape() != want.as_slice() {
            return Err(werr(path, format!("variable {name} has shape {:?}, network needs {want:?}", view.shape())));
        }
        if view.dtype() != Dtype::F32 {
            return Err(werr(path, format!("variable {name} has dtype {:?}, expected F32", view.dtype())));
        }
        let data: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let shape: Vec<i64> = want.iter().map(|&d| d as i64).collect();
        let t = Tensor::from_slice(&data).view(shape.as_slice());
        if t.isfinite().logical_not().any().int64_value(&[]) != 0 {
            return Err(werr(path, format!("variable {name} holds NaN or infinite values")));
        }
        staged.push((var, t));
    }
    let extra: Vec<String> = st.names().into_iter().filter(|n| !names.iter().any(|m| m == *n)).map(|n| n.to_string()).collect();
    if !extra.is_empty() {
        return Err(werr(path, format!("file has variables the network lacks: {}", extra.join(", "))));
    }
    tch::no_grad(|| {
        for (mut var, t) in staged {
            var.copy_(&t.to_device(var.device()).to_kind(var.kind()));
        }
    });
    Ok(meta)
}

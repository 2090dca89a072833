fn main() {
    let r = mbfc_config::Loader::new().overrides(std::env::args().skip(1)).load();
    match r { Ok(_) => println!("ok"), Err(e) => println!("{e}") }
}
